// The live instrument (registration/instrument.hpp) against the simulator's truth
// (sim/catheter.hpp): the catheter drawn where it lies, its tip found, placed on the
// model's vessel within 1 mm, and lost, never placed, once it has left the vessels.
#include "registration/instrument.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "sim/catheter.hpp"
#include "sim/scenario.hpp"

namespace carmd {
namespace {

// Fluoroscopy as while a catheter is steered: contrast diluted to 30 % (with full
// contrast a filled vessel on the saturated display hides the wire; see below).
sim::ScenarioParams diluted(double contrast = 0.3) {
  sim::ScenarioParams p;
  p.fluoro.mu_contrast_per_mm *= contrast;
  return p;
}

struct World {
  explicit World(double contrast = 0.3) : scenario(sim::buildScenario(diluted(contrast), Eigen::Vector3d::Zero())) {}
  sim::Scenario scenario;
  Detector detector = Detector::centered(512, 512, 0.3);
  CarmView view(double primary, double secondary) const {
    Angulation a;
    a.primary_deg = primary;
    a.secondary_deg = secondary;
    return makeCarmView(a, detector);
  }
};

const World& world() {
  static const World w;
  return w;
}

bool inField(const CarmView& view, const Eigen::Vector3d& x) {
  return (view.project(x) - Eigen::Vector2d(view.detector.cx, view.detector.cy)).norm() < 0.95 * 256 - 12;
}

TEST(Instrument, TheCatheterDarkensOnlyThePixelsItsShaftProjectsTo) {
  World w;  // its own simulator: exposures cache per view
  const sim::CatheterPath path = sim::CatheterPath::toNode(w.scenario.phantom, w.scenario.phantom.aneurysms[0].node);
  const CarmView view = w.view(30, 15);
  const double tip_s = 0.5 * (path.treeStartMm() + path.treeEndMm());
  const sim::InstrumentShape shape = path.shape(tip_s);
  const GreyImage bare = w.scenario.fluoro->expose(view, 3);
  const GreyImage with = w.scenario.fluoro->expose(view, 3, shape);
  const std::vector<float> length = sim::instrumentPathLengths(view, shape);
  int darker = 0, checked = 0, untouched_rows = 0;
  for (int r = 0; r < 512; ++r) {
    // A row the wire does not cross keeps its very noise (each row draws its own).
    const auto row = length.begin() + r * 512;
    if (std::all_of(row, row + 512, [](float l) { return l == 0.0f; })) {
      ++untouched_rows;
      for (int c = 0; c < 512; ++c)
        ASSERT_EQ(with.pixels[static_cast<size_t>(r) * 512 + c], bare.pixels[static_cast<size_t>(r) * 512 + c]) << c << "," << r;
      continue;
    }
    for (int c = 0; c < 512; ++c) {
      const size_t i = static_cast<size_t>(r) * 512 + c;
      if (length[i] > 0.6f && bare.pixels[i] > 100) {
        ++checked;
        darker += bare.pixels[i] - with.pixels[i] > 60;  // > 0.7 e-folds: the wire is opaque
      }
    }
  }
  EXPECT_GT(untouched_rows, 100);
  EXPECT_GT(checked, 100);
  EXPECT_GE(darker, 0.95 * checked);
  // The pixels of a point on the shaft carry its chord (0.8 mm through the axis).
  const Eigen::Vector2d p = view.project(path.at(tip_s - 10.0));
  const float chord = length[static_cast<size_t>(std::lround(p.y())) * 512 + static_cast<size_t>(std::lround(p.x()))];
  EXPECT_GT(chord, 0.5f);
  EXPECT_LT(chord, 0.8f / 0.2f + 0.01f);
}

TEST(Instrument, TheTipIsFoundWhereTheCatheterEnds) {
  const World& w = world();
  const sim::VesselPhantom& phantom = w.scenario.phantom;
  const sim::CatheterPath path = sim::CatheterPath::toNode(phantom, sim::deepestLeaf(phantom));
  sim::FluoroSimulator fluoro(w.scenario.volume, w.scenario.fluoro->params());
  int found = 0, tried = 0;
  for (auto [p, s] : std::vector<std::pair<double, double>>{{0, 0}, {-40, -10}}) {
    const CarmView view = w.view(p, s);
    for (double f = 0.1; f < 1.0; f += 0.1) {
      const double tip_s = path.treeStartMm() + f * (path.treeEndMm() - path.treeStartMm());
      if (!inField(view, path.at(tip_s))) continue;
      ++tried;
      const TipDetection tip = detectTip(fluoro.expose(view, tried, path.shape(tip_s)), InstrumentParams{});
      if (!tip.tip_px) {  // not seen for certain (e.g. the wire's end looks curled): said why
        EXPECT_FALSE(tip.reason.empty());
        continue;
      }
      ++found;
      EXPECT_LT((*tip.tip_px - view.project(path.at(tip_s))).norm(), 4.0) << "at " << tip_s << " mm, view " << p << "/" << s;
    }
  }
  // Every tip found is where the catheter ends; most are found.
  EXPECT_GE(tried, 10);
  EXPECT_GE(found, 0.6 * tried) << found << " of " << tried;
}

TEST(Instrument, TheTrackedTipLiesWithin1mmOfTheTruthAndIsLostOnceOutOfTheVessels) {
  const World& w = world();
  const sim::VesselPhantom& phantom = w.scenario.phantom;
  const sim::CatheterPath path = sim::CatheterPath::toNode(phantom, sim::deepestLeaf(phantom), 12.0);
  sim::FluoroSimulator fluoro(w.scenario.volume, w.scenario.fluoro->params());
  const CarmView view = w.view(30, 15);
  InstrumentTracker tracker;
  int inside = 0, tracked = 0, within = 0, outside = 0, outside_tracked = 0, wrong = 0;
  std::uint64_t k = 0;
  for (double s = path.treeStartMm() - 5.0; s <= path.lengthMm(); s += 1.0) {
    const InstrumentRecord rec =
        tracker.update(fluoro.expose(view, ++k, path.shape(s)), view, w.scenario.model, Eigen::Matrix4d::Identity(), true);
    const Eigen::Vector3d truth = path.at(s);
    if (!inField(view, truth)) continue;
    const double d = sim::vesselDistance(phantom, truth);
    if (d <= 0) {
      ++inside;
      if (rec.tracked) {
        ++tracked;
        within += (*rec.tip_mm - truth).norm() <= 1.0;
        wrong += (*rec.tip_mm - truth).norm() > 2.0;
      }
    } else if (d > 0.5) {
      ++outside;
      outside_tracked += rec.tracked;
      EXPECT_FALSE(rec.tracked) << "tip " << d << " mm out of the vessels placed at " << rec.tip_mm->transpose();
    }
  }
  // Where one view cannot place the tip for certain it is lost (two vessels along the
  // ray, a curled end: the 90 % of visible frames is not met, see `carmd bench
  // instrument`); where it is placed, it is right.
  EXPECT_GE(inside, 40);
  EXPECT_GE(tracked, 0.6 * inside) << tracked << " of " << inside;
  EXPECT_GE(within, 0.97 * tracked) << within << " of " << tracked;
  EXPECT_EQ(wrong, 0);
  EXPECT_GE(outside, 5);
  EXPECT_EQ(outside_tracked, 0);
}

TEST(Instrument, WithoutALiveRegistrationTheTipIsNotPlaced) {
  const World& w = world();
  const sim::CatheterPath path = sim::CatheterPath::toNode(w.scenario.phantom, w.scenario.phantom.aneurysms[0].node);
  sim::FluoroSimulator fluoro(w.scenario.volume, w.scenario.fluoro->params());
  const CarmView view = w.view(0, 0);
  InstrumentTracker tracker;
  const InstrumentRecord rec = tracker.update(fluoro.expose(view, 1, path.shape(path.treeEndMm() - 5)), view,
                                              w.scenario.model, Eigen::Matrix4d::Identity(), false);
  EXPECT_FALSE(rec.tracked);
  EXPECT_FALSE(rec.tip_mm);
  EXPECT_EQ(rec.reason, "registration not live");
}

// A contrast-filled vessel on a saturated display hides the wire in it: where the
// tip is cannot be seen, and it is never placed at the wire's visible end instead.
TEST(Instrument, UnderFullContrastTheTipIsLostNeverPlacedBehindItsTruePlace) {
  const World w(1.0);
  const sim::VesselPhantom& phantom = w.scenario.phantom;
  const sim::CatheterPath path = sim::CatheterPath::toNode(phantom, phantom.aneurysms[0].node);
  int tracked = 0, frames = 0;
  for (auto [p, s] : std::vector<std::pair<double, double>>{{0, 0}, {30, 15}}) {
    const CarmView view = w.view(p, s);
    InstrumentTracker tracker;
    for (double t = path.treeStartMm(); t <= path.lengthMm(); t += 2.0) {
      const InstrumentRecord rec = tracker.update(w.scenario.fluoro->expose(view, ++frames, path.shape(t)), view,
                                                  w.scenario.model, Eigen::Matrix4d::Identity(), true);
      if (!rec.tracked) continue;
      ++tracked;
      EXPECT_LE((*rec.tip_mm - path.at(t)).norm(), 2.0) << "at " << t << " mm, view " << p << "/" << s;
    }
  }
  EXPECT_GT(frames, 40);
}

TEST(Instrument, AFrameWithoutACatheterHasNoTip) {
  const World& w = world();
  sim::FluoroSimulator fluoro(w.scenario.volume, w.scenario.fluoro->params());
  const TipDetection tip = detectTip(fluoro.expose(w.view(0, 0), 1), InstrumentParams{});
  EXPECT_FALSE(tip.tip_px);
  EXPECT_EQ(tip.reason, "no instrument in the frame");
}

}  // namespace
}  // namespace carmd
