#pragma once
// How carmd shows long work (core/progress.hpp) on stderr: a bar with the
// percentage and the time left when stderr is a terminal, else one JSON line per
// report: {"progress": task, "percent": .., "eta_s": .., "elapsed_s": .., "detail": .., "done": ..}.
namespace carmd {

// Installs the printer for the whole process (once, at start-up).
void installProgressPrinter();

}  // namespace carmd
