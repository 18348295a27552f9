#pragma once
// Video files through FFmpeg (libavformat, libavcodec, libswscale): grabber captures
// and screen recordings read as grey frames with their container timestamps, and a
// lossless writer (FFV1 in Matroska) at the frames' own bit depth.
//
// A frame's time is its presentation timestamp from the video's first frame. Grey
// formats (gray, gray10/12/14/16) are copied as stored, so FFV1 written here reads
// back bit for bit. Planar YUV (what H.264/HEVC captures and screen recordings hold)
// gives its luma at its depth: as stored when the video says full range, else
// stretched from the video range (16..235 at 8 bits) to the whole range. Anything
// else (RGB, packed YUV) is converted to grey by libswscale, 8 or 16 bits.
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/image.hpp"
#include "core/time.hpp"

namespace carmd::drivers {

// Unreadable file, no video stream, a codec FFmpeg cannot decode, a bad crop; the
// message names the file.
class VideoError : public InputError {
 public:
  explicit VideoError(const std::string& what) : InputError(what, "video") {}
};

// A rectangle of the picture to keep (captures with burned-in margins), pixels.
struct VideoCrop {
  int x = 0;
  int y = 0;
  int width = 0;
  int height = 0;
};
// "X,Y,W,H" as on the command line; throws VideoError naming `what` otherwise.
VideoCrop parseVideoCrop(const std::string& text, const std::string& what);

// Whether `path` names a video file by its extension (.mkv .mp4 .avi .mov .webm .m4v),
// which is how `carmd replay` tells a video from a DICOM run.
bool isVideoFileName(const std::string& path);

struct VideoInfo {
  std::string path;
  std::string codec;                     // FFmpeg's codec name, e.g. "ffv1", "h264"
  std::string pixel_format;              // e.g. "gray16le", "yuv420p"
  int width = 0;                         // after the crop
  int height = 0;
  int bits = 8;                          // of the grey frames it yields
  std::vector<TimeNs> frame_offsets_ns;  // every frame's, from the first (0), in display order
};

// Decodes one video stream frame by frame, in display order.
class VideoReader {
 public:
  // Reads every packet's timestamp first (frame count and times without decoding).
  // Frames are decoded one at a time: memory does not grow with the video's length.
  explicit VideoReader(const std::string& path, std::optional<VideoCrop> crop = std::nullopt);
  ~VideoReader();
  VideoReader(const VideoReader&) = delete;
  VideoReader& operator=(const VideoReader&) = delete;

  const VideoInfo& info() const { return info_; }
  // The next frame and its time from the first frame; nullopt at the end. A frame the
  // decoder concealed errors in (CRCs are checked) is marked damaged; one that does not
  // decode at all comes as a black picture marked damaged. Both are logged.
  struct Decoded {
    GreyImage image;
    TimeNs offset_ns = 0;  // negative: not known (a frame that did not decode)
    bool damaged = false;  // e.g. an FFV1 slice CRC mismatch: never shown live
  };
  std::optional<Decoded> next();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  VideoInfo info_;
};

// Writes grey frames losslessly: FFV1 (version 3, every frame a key frame, slice CRCs)
// in Matroska, gray8 for frames of up to 8 bits, gray16le above. Matroska keeps
// timestamps in milliseconds. close() finishes the file; the destructor closes too
// (errors then only logged).
class VideoWriter {
 public:
  VideoWriter(const std::string& path, int width, int height, int bits);
  ~VideoWriter();
  VideoWriter(const VideoWriter&) = delete;
  VideoWriter& operator=(const VideoWriter&) = delete;

  // `offset_ns` from the first frame, increasing. Throws RuntimeFailure on a write error.
  void write(const GreyImage& image, TimeNs offset_ns);
  // Hands every frame written so far to the kernel (Matroska's open cluster ends): a
  // process that dies after this leaves a file that plays up to that frame. Throws
  // RuntimeFailure if the file could not be written (the disk full).
  void flush();
  void close();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace carmd::drivers
