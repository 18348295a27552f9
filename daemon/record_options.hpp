#pragma once
// What the recorder writes ([record]); daemon/recorder.hpp writes it.
#include "core/options.hpp"

namespace carmd {

// [record]
struct RecordOptions {
  long png_every = 1;  // a PNG of every n-th frame (the record of every frame is kept)
  // The black-box recording of the inputs (daemon/raw_recorder.hpp), in DIR/raw.
  bool raw = false;
  double raw_max_mb = 100000.0;  // the raw recording stops (a clear error, the run goes on) past this
  long raw_queue_frames = 64;    // frames waiting for the disk before more are dropped (counted)

  template <class V>
  void visitFields(V& v) {
    v.field("png_every", png_every,
            "a PNG of every n-th output frame (1: all); every frame's record is kept in frames.jsonl", Range{1, 1e6});
    v.field("raw", raw,
            "also keep every input (raw frames, angulation, mirror input, the room's requests) in DIR/raw for carmd replay "
            "(--record-raw DIR names its own directory)");
    v.field("raw_max_mb", raw_max_mb, "disk the raw recording may take; past it, it stops with an error and the run goes on",
            Range{1, 1e9});
    v.field("raw_queue_frames", raw_queue_frames,
            "raw frames waiting for the disk before more are dropped and counted (real time; step mode waits)",
            Range{2, 4096});
  }
};

}  // namespace carmd
