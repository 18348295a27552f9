#pragma once
// What the recorder writes ([record]); daemon/recorder.hpp writes it.
#include "core/options.hpp"

namespace carmd {

// [record]
struct RecordOptions {
  long png_every = 1;  // a PNG of every n-th frame (the record of every frame is kept)

  template <class V>
  void visitFields(V& v) {
    v.field("png_every", png_every,
            "a PNG of every n-th output frame (1: all); every frame's record is kept in frames.jsonl", Range{1, 1e6});
  }
};

}  // namespace carmd
