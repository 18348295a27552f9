#pragma once
// A carmd recording (daemon/recorder.hpp: DIR/frames/NNNNNN.png, DIR/frames.jsonl,
// DIR/summary.json) as DICOM: the composited run as one Multi-frame True Color
// Secondary Capture image per plane, with its frame times, the source run's patient
// and study when the recording replayed a DICOM XA run, and new series and instance
// UIDs. Written once into DIR/pacs/, so a retried send sends the same instances.
#include <filesystem>
#include <string>
#include <vector>

namespace carmd::drivers {

struct RecordingExport {
  std::vector<std::filesystem::path> overlay;  // DIR/pacs/overlay[-B].dcm, one per plane
  std::vector<std::filesystem::path> raw;      // the replayed DICOM run(s), as they are
  std::size_t frames = 0;                      // composited frames in all
};

// Converts the recording (or reuses DIR/pacs/ written by an earlier call). Throws
// InputError naming the file and what is wrong (no recording, unfinished, a PNG
// missing, frames of changing size, a replayed run that is gone).
RecordingExport exportRecording(const std::filesystem::path& dir);

}  // namespace carmd::drivers
