#pragma once
// `carmd bench frame-path`: the per-frame composite cost (window/level + overlay +
// mirror) against the bare window/level conversion in the same process, and with the
// GL 3D layer re-rendering on the same cores. JSON on stdout; nothing asserts on it.

namespace carmd {

struct BenchFramePathFlags {
  int size = 1024;        // frame width and height
  int iterations = 300;   // timed frames (after 10 warm-up frames)
  bool json = false;      // JSON only (the default prints JSON too)
};

int benchFramePath(const BenchFramePathFlags& flags);

}  // namespace carmd
