#pragma once
// carmd's configuration: the embedded default TOML, a user file over it, flags
// over both. Every key is declared once in config.cpp's schema with its range;
// the default file documents them (default_config.toml).
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "core/error.hpp"
#include "core/geometry.hpp"
#include "core/mirror_controller.hpp"

namespace carmd {

// Bad configuration: the message names the file, line and key.
class ConfigError : public InputError {
 public:
  explicit ConfigError(const std::string& what) : InputError(what, "config") {}
};

enum class Pacing { RealTime, Step };

struct Config {
  struct Run {
    long frames = 0;
    Pacing pacing = Pacing::RealTime;
  } run;
  Detector detector;
  int bits = 8;
  Angulation angulation;
  double stale_after_ms = 200.0;
  double carm_update_hz = 50.0;
  struct Move {
    bool enabled = false;
    double primary_deg = 0.0, secondary_deg = 0.0, start_s = 0.0, duration_s = 0.0;
  } move;
  struct Sim {
    long seed = 7;
    double fps = 15.0;
    int generations = 4;
    double aneurysm_radius_mm = 4.0;
    int volume_dim = 256;
    double voxel_mm = 0.5;
    double photons_per_pixel = 4000.0;
    double electronic_noise = 3.0;
    double shutter_radius = 0.95;
  } sim;
  struct Mirror {
    double distance_mm = 60.0, half_size_mm = 25.0, azimuth_deg = 0.0, elevation_deg = 0.0;
    double input_hz = 30.0, azimuth_amplitude_deg = 60.0, elevation_amplitude_deg = 20.0, period_s = 16.0;
    bool circle = false;
    double rim_mm = 1.5;
  } mirror;
  struct Overlay {
    DepthEncoding encoding = DepthEncoding::RGB;
    bool roi = true;
    double roi_radius_mm = 30.0;
    double roi_outside_factor = 0.25;
    bool mirror = true;
    int line_px = 2;
    double window = 0.0, level = 0.0;
    bool gl = true;  // the EGL ray caster; false: CPU centerlines
    double occlusion_w = 0.7, contour_exponent = 1.0, opacity_per_mm = 0.9, threshold = 0.5, step_mm = 0.5;
    bool depth_fade = false;
    bool occlusive = true;  // Eq 7; false: Eq 5-6
    double value_min = 0.0, value_max = 0.0;  // both 0: automatic
  } overlay;
  int egl_device = -1;
  // Where frames, angulation and mirror input come from outside --sim, and where
  // the composited frames go besides the recording.
  struct Input {
    std::string frames = "v4l2";      // v4l2
    std::string angulation = "serial";  // serial | udp
    std::string mirror = "hid";        // hid | script (the simulator's scripted swing) | none
    std::string v4l2_device = "/dev/video0";  // path, card or bus name
    std::vector<std::string> v4l2_formats = {"Y16", "Y12", "Y10", "GREY", "YUYV", "MJPG"};
    int v4l2_buffers = 4;
    double v4l2_fps = 15.0;
    double no_signal_after_frames = 5.0;
    std::string serial_device = "/dev/ttyUSB0";
    int serial_baud = 115200;
    std::string udp_bind = "0.0.0.0";
    int udp_port = 5005;
    std::string hid_device = "any";  // VID:PID, VID:PID@page:usage, usage=page:usage, /dev/hidrawN, any
  } input;
  struct Output {
    std::string v4l2_device;  // e.g. a v4l2loopback node; empty: none
    std::string v4l2_format = "YUYV";
    std::string display = "none";  // none | window (X11) | kms (DRM/KMS, no X server)
    std::string drm_device = "/dev/dri/card0";
    std::string connector;  // kms: empty = the first connected
    int window_width = 1024, window_height = 1024;
    bool fullscreen = false;
  } output;
  struct Registration {
    bool tracking = true;               // refine per frame on a worker thread
    double min_vessel_fraction = 2e-3;  // less vessel signal: the frame is skipped
    double max_from_machine_deg = 15.0, max_from_machine_mm = 30.0;
    // Simulator only: how far the stored (machine) model pose is from the truth,
    // a rotation about the model centroid and a shift, so tracking has work to do.
    double sim_error_deg = 0.0;
    Eigen::Vector3d sim_error_mm = Eigen::Vector3d::Zero();
  } registration;
};

std::string_view defaultConfigToml();

// `overrides` are (key, TOML value) pairs from the command line, e.g. ("sim.seed", "3").
// Throws ConfigError; also checks that the geometry can exist (SID > SOD...).
Config loadConfig(const std::optional<std::string>& path,
                  const std::vector<std::pair<std::string, std::string>>& overrides = {});

}  // namespace carmd
