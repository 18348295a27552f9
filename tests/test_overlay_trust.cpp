// When a frame whose geometry is fresh must still not be shown live: the angulation
// jumped (a glitch: faster than a C-arm moves, with no motion reported) since the pose
// drawn was fitted, or the newest registration attempts keep failing to confirm a
// refined pose. What the soak's registration-divergence faults found (docs/trust.md).
#include <gtest/gtest.h>

#include "daemon/compositor.hpp"
#include "daemon/config.hpp"

using namespace carmd;

namespace {

struct Bench {
  Config config = [] {
    Config c = loadConfig(std::nullopt);
    c.overlay.renderer = OverlayRenderer::Cpu;
    c.detector = Detector::centered(128, 128, 1.0);
    return c;
  }();
  VesselModel model = [] {
    VesselModel m;
    m.points = {{0, 0, 0}, {10, 0, 0}, {0, 10, 0}};
    m.radii_mm = {1, 1, 1};
    m.segments = {{0, 1}, {0, 2}};
    return m;
  }();
  MirrorController mirror{config.mirror};
  Compositor compositor{config, config.detector, model, Eigen::Vector3d::Zero(), 2.0, mirror, nullptr, false, ""};

  // A frame at t_ms with the sample of `primary_deg` taken 10 ms before it.
  FrameRecord frame(double t_ms, double primary_deg, const TrackedRegistration& reg, bool moving = false) {
    Frame f;
    f.image = GreyImage(128, 128, 8);
    f.t_capture_ns = static_cast<TimeNs>(t_ms * kNsPerMs);
    Timed<Angulation> a;
    a.t_ns = f.t_capture_ns - 10 * kNsPerMs;
    a.value = config.angulation;
    a.value.primary_deg = primary_deg;
    a.value.moving = moving;
    const Compositor::Geometry g = compositor.judgeGeometry(f, a, f.t_capture_ns);
    return compositor.compose(f, a, g, reg).record;
  }
};

TrackedRegistration accepted(double t_frame_ms) {
  TrackedRegistration r;
  r.shown.status = RegistrationStatus::Ok;
  r.shown.t_frame_ns = static_cast<TimeNs>(t_frame_ms * kNsPerMs);
  r.last_attempt = r.shown;
  r.views = 1;
  r.confirmed = true;
  return r;
}

}  // namespace

TEST(OverlayTrust, AnAngulationJumpIsNotLiveUntilAPoseFittedAfterItConfirmsIt) {
  Bench b;
  EXPECT_EQ(b.frame(1000, 30.0, accepted(990)).state, OverlayState::Live);
  EXPECT_EQ(b.frame(1033, 30.0, accepted(1020)).state, OverlayState::Live);
  // 8 degrees in 33 ms, and the C-arm said nothing of a move.
  const FrameRecord jumped = b.frame(1066, 38.0, accepted(1050));
  EXPECT_EQ(jumped.state, OverlayState::Stale);
  EXPECT_NE(jumped.reason.find("angulation jumped 8.0 deg"), std::string::npos) << jumped.reason;
  // Still the pose fitted before the jump: still not live.
  EXPECT_EQ(b.frame(1100, 38.0, accepted(1050)).state, OverlayState::Stale);
  // A first fit after the jump (the sample of 1056 ms) that no second fit agrees
  // with yet: not yet.
  TrackedRegistration first = accepted(1066);
  first.confirmed = false;
  EXPECT_EQ(b.frame(1133, 38.0, first).state, OverlayState::Stale);
  // Two agreeing fits after the jump: live again.
  EXPECT_EQ(b.frame(1166, 38.0, accepted(1100)).state, OverlayState::Live);
}

// The jump is the frame's geometry's to report, before registration: the frame loop
// tells the tracker to start again from the machine pose for that frame.
TEST(OverlayTrust, TheFrameWhoseAngulationJumpedSaysSoInItsGeometry) {
  Bench b;
  const auto judge = [&](double t_ms, double primary_deg, bool moving = false) {
    Frame f;
    f.image = GreyImage(128, 128, 8);
    f.t_capture_ns = static_cast<TimeNs>(t_ms * kNsPerMs);
    Timed<Angulation> a{f.t_capture_ns - 10 * kNsPerMs, b.config.angulation};
    a.value.primary_deg = primary_deg;
    a.value.moving = moving;
    return b.compositor.judgeGeometry(f, a, f.t_capture_ns);
  };
  EXPECT_EQ(judge(1000, 30.0).jump, "");
  const Compositor::Geometry jumped = judge(1033, 38.0);
  EXPECT_EQ(jumped.jump, "angulation jumped 8.0 deg in 33 ms without motion");
  EXPECT_EQ(jumped.state, OverlayState::Live) << "fresh in its geometry; the doubt is the registration's";
  EXPECT_EQ(judge(1066, 38.0).jump, "") << "once: the next frame's sample agrees with it";
  EXPECT_EQ(judge(1100, 30.0, /*moving=*/true).jump, "") << "a move the C-arm reports is no jump";
}

TEST(OverlayTrust, TrackingThatFellBackToTheMachinePoseIsNotLiveUntilTwoFitsAgree) {
  Bench b;
  EXPECT_EQ(b.frame(1000, 30.0, accepted(990)).state, OverlayState::Live);
  TrackedRegistration fell;
  fell.shown.reason = "tracking restarted from the machine pose after 2 failed attempts in a row";
  fell.last_attempt.status = RegistrationStatus::Failed;
  const FrameRecord r = b.frame(1033, 30.0, fell);
  EXPECT_EQ(r.state, OverlayState::Stale);
  EXPECT_NE(r.reason.find("tracking restarted"), std::string::npos) << r.reason;
  TrackedRegistration first = accepted(1040);
  first.confirmed = false;
  EXPECT_EQ(b.frame(1066, 30.0, first).state, OverlayState::Stale);
  EXPECT_EQ(b.frame(1100, 30.0, accepted(1070)).state, OverlayState::Live);
}

TEST(OverlayTrust, AMoveTheCarmReportsIsNotAJump) {
  Bench b;
  EXPECT_EQ(b.frame(1000, 30.0, accepted(990)).state, OverlayState::Live);
  EXPECT_EQ(b.frame(1033, 38.0, accepted(990), /*moving=*/true).state, OverlayState::Stale);  // moving: stale anyway
  const FrameRecord after = b.frame(1066, 38.0, accepted(990));
  EXPECT_EQ(after.state, OverlayState::Live) << after.reason;
  // A slow drift (a degree a second) is no jump either.
  EXPECT_EQ(b.frame(1100, 38.03, accepted(990)).state, OverlayState::Live);
}

TEST(OverlayTrust, ARefinedPoseTheNewestAttemptsFailToConfirmIsNotLive) {
  Bench b;
  TrackedRegistration r = accepted(990);
  EXPECT_EQ(b.frame(1000, 30.0, r).state, OverlayState::Live);
  r.last_attempt.status = RegistrationStatus::Failed;
  r.last_attempt.reason = "too few inliers";
  // Unconfirmed for 110 ms (< 250): a single failure is not yet a doubt.
  EXPECT_EQ(b.frame(1100, 30.0, r).state, OverlayState::Live);
  const FrameRecord doubtful = b.frame(1300, 30.0, r);
  EXPECT_EQ(doubtful.state, OverlayState::Stale);
  EXPECT_NE(doubtful.reason.find("registration unconfirmed for 310 ms (too few inliers)"), std::string::npos)
      << doubtful.reason;
  // The stored (machine) pose that tracking never left is not a refined pose: it is
  // shown, the banner saying the attempts fail.
  TrackedRegistration machine;
  machine.last_attempt.status = RegistrationStatus::Failed;
  EXPECT_EQ(b.frame(1333, 30.0, machine).state, OverlayState::Live);
}
