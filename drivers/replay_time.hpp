#pragma once
// When frame k of a recording (a DICOM XA run, a video file) plays, relative to the
// pacer's origin: the recorded offsets from its first frame, looped with one mean
// frame interval between the last frame and the next loop.
#include <cstdint>
#include <vector>

#include "core/time.hpp"

namespace carmd::drivers {

TimeNs replayTime(const std::vector<TimeNs>& frame_offsets_ns, std::uint64_t k);

// A replayed angulation sample is published this long before its time (and stamped
// with its time), so a frame captured at that very time finds it valid in real time
// too, however the two source threads are scheduled.
constexpr TimeNs kAngulationLeadNs = 1'000'000;

}  // namespace carmd::drivers
