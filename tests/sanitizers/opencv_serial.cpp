// Preloaded into every process of a TSan test run (scripts/sanitize.sh thread): OpenCV's
// parallel loops run on the calling thread.
//
// OpenCV parallelises its image functions with oneTBB, and neither is built with TSan:
// the join at the end of a parallel loop is invisible to it, so every buffer that OpenCV
// allocates on a TBB worker and the caller frees after the join is reported as a race
// (cv::Mat::create against cv::Mat::release, imgproc's temporaries; carmd's feature maps
// showed them in every threaded run). OPENCV_FOR_THREADS_NUM=1 does not keep the workers
// out, and a suppression by library would hide carmd's own races through OpenCV too. This
// definition of cv::parallel_for_ takes the place of OpenCV's (calls into libopencv_core
// from carmd and from OpenCV's other libraries go through the dynamic linker) and runs
// the body over the whole range, as OpenCV itself does for a nested loop. It is built
// without sanitizers and links no OpenCV library (the body is called through its
// vtable), so the programs without OpenCV that a test starts load only libstdc++ more.
#include <opencv2/core/utility.hpp>

namespace cv {
void parallel_for_(const Range& range, const ParallelLoopBody& body, double /*nstripes*/) {
  if (range.end > range.start) body(range);
}
}  // namespace cv
