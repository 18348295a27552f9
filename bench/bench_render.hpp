#pragma once
// `carmd bench render`: ms per 3D layer of the GL ray caster, 256^3 and 512^3 phantoms
// at 512^2 and 1024^2, mirror off and on, against brute force (no empty-space
// skipping, no early termination). JSON on stdout; nothing asserts on it.

namespace carmd {

struct BenchRenderFlags {
  int iterations = 5;           // timed layers per case (median reported)
  bool json = false;            // JSON only (the default prints JSON too)
  bool quick = false;           // 256^3 at 512^2 only
  bool no_brute_force = false;  // skip the reference (no ratios)
};

int benchRender(const BenchRenderFlags& flags);

}  // namespace carmd
