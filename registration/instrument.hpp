#pragma once
// The live instrument (issue 14; the paper's future work, §5): the catheter or
// guidewire tip found in the live frame and back-projected onto the registered
// vessel model, so that the mirror can show from the side where the tip is. The tip
// lies inside a vessel, so of the model's vessels along the tip's ray the one the
// wire runs in holds it; where none does, or several could, the tip is lost, never
// placed on a guess.
#include <Eigen/Core>
#include <optional>
#include <string>
#include <vector>

#include "core/geometry.hpp"
#include "core/image.hpp"
#include "core/options.hpp"
#include "core/vessel_model.hpp"

namespace carmd {

struct InstrumentParams {
  bool enabled = false;  // ~12 ms per 512^2 frame in the frame loop: on where an instrument is steered
  // The wire: dark structures narrower than max_width_px (a grey closing removes
  // them, vessels stay), darker than min_darkening of the grey range. The simulator's
  // 0.8 mm catheter is 3.5 px wide at 0.3 mm pitch, its thinnest vessels 8 px.
  int max_width_px = 7;
  double min_darkening = 0.25;
  int min_length_px = 15;   // shorter dark fragments are not a wire
  int max_gap_px = 30;      // across a region too dark to show it, the wire goes on in line this far
  int border_px = 16;       // a wire end this close to the field's edge is where it enters
  // Back-projection: a vessel holds the tip when the tip's ray passes within its
  // radius + radius_tolerance_mm of its centreline.
  double radius_tolerance_mm = 0.5;
  // The wire behind the tip (support_mm of it at the place's depth) must lie on the
  // projected vessels near the chosen place (within near_mm of it along the tree), at
  // least min_support of it.
  double support_mm = 4.0;
  double near_mm = 15.0;
  double min_support = 0.8;
  double max_step_mm = 3.0;  // per frame from the last tracked tip, along the tree: farther is another vessel

  template <class V>
  void visitFields(V& v) {
    v.field("enabled", enabled, "find the catheter or guidewire tip and show it in the overlay and the mirror");
    v.field("max_width_px", max_width_px, "the wire is darker and narrower than this (vessels are wider)",
            Range{3, 64});
    v.field("min_darkening", min_darkening, "how much darker than its surroundings, fraction of the grey range",
            Range{0.01, 1});
    v.field("min_length_px", min_length_px, "shorter dark fragments are not a wire", Range{3, 10000});
    v.field("radius_tolerance_mm", radius_tolerance_mm,
            "the tip's ray must pass this close to a vessel's lumen (registration error)", Range{0, 10});
    v.field("min_support", min_support, "fraction of the wire behind the tip that must lie on the vessel",
            Range{0, 1});
    v.field("max_step_mm", max_step_mm, "farthest the tip may move along the tree per frame since it was tracked",
            Range{0.1, 100});
  }
};

// The wire's tip in one frame, and the wire behind it (tip first, pixel centres).
struct TipDetection {
  std::optional<Eigen::Vector2d> tip_px;
  std::vector<Eigen::Vector2d> wire_px;
  std::string reason;  // why none was found
};

// Finds the wire's tip. `previous_tip_px`, when given, tells the tip from the entry
// where neither end of the wire is at the field's edge.
TipDetection detectTip(const GreyImage& frame, const InstrumentParams& params,
                       const std::optional<Eigen::Vector2d>& previous_tip_px = std::nullopt);

struct InstrumentRecord {
  bool tracked = false;
  std::optional<Eigen::Vector2d> tip_px;   // the detected tip (lost tips keep theirs when found)
  std::optional<Eigen::Vector3d> tip_mm;   // patient LPS, on the model's vessel (tracked only)
  std::string reason;                      // why lost
};

// The tip's 3D place on the model (model -> patient by `pose`) seen through `view`.
// With the last tracked tip, only places the tip can have moved to along the tree
// (max_step_mm per frame since, `frames_since_prior`) are taken.
InstrumentRecord backProjectTip(const TipDetection& tip, const CarmView& view, const VesselModel& model,
                                const Eigen::Matrix4d& pose, const InstrumentParams& params,
                                const std::optional<Eigen::Vector3d>& previous_tip_mm = std::nullopt,
                                int frames_since_prior = 1);

// Frame to frame: detection and back-projection with the last tracked tip as prior.
class InstrumentTracker {
 public:
  explicit InstrumentTracker(InstrumentParams params = {}) : params_(params) {}
  // `pose_live`: whether the registration may be shown (else the tip is lost with it).
  InstrumentRecord update(const GreyImage& frame, const CarmView& view, const VesselModel& model,
                          const Eigen::Matrix4d& pose, bool pose_live);
  void setParams(const InstrumentParams& params) { params_ = params; }

 private:
  static constexpr int kPriorFrames = 15;  // lost this long, the last tracked tip is forgotten
  InstrumentParams params_;
  int lost_frames_ = 0;
  std::optional<Eigen::Vector2d> last_px_;
  std::optional<Eigen::Vector3d> last_mm_;
};

}  // namespace carmd
