#pragma once
// Where composited output frames (BGR8 cv::Mat, daemon/compositor.hpp) are shown:
// a window on an X server (the bench) or fullscreen on a DRM/KMS connector through
// GBM (the kiosk, no X server). Both present with EGL + OpenGL on a thread of their
// own, so show() only copies the frame into a one-slot mailbox: the newest frame
// wins and a slow display never stalls the pipeline.
#include <chrono>
#include <cstdint>
#include <memory>
#include <string>

#include "core/options.hpp"
#include "core/device_status.hpp"
#include "render/egl_context.hpp"  // RenderError

namespace cv {
class Mat;
}

namespace carmd {

// Opening a display failed: the message names what is missing (no DISPLAY, an X
// server that cannot be opened, no DRM device, no connected connector, an EGL or GL
// failure) and what was found instead.
class DisplayError : public RenderError {
 public:
  using RenderError::RenderError;
};

struct DisplayOptions {
  std::string kind = "window";               // "window" (X11) or "kms" (DRM/KMS + GBM)
  std::string x_display;                     // window: the X display; empty = $DISPLAY
  std::string drm_device = "/dev/dri/card0"; // kms: the DRM card node
  std::string connector;                     // kms: e.g. "HDMI-A-1"; empty = the first connected
  int width = 1280, height = 720;            // window: its size (kms: the connector's preferred mode)
  bool fullscreen = false;                   // window: screen-sized, _NET_WM_STATE_FULLSCREEN
  std::string title = "carmd";               // window: its title
  double max_fps = 0;                        // presents at most this often (0 = as the display allows)

  // The configured display ([output.display]); the kind is the daemon's choice (or none).
  template <class V>
  void visitFields(V& v) {
    v.field("drm_device", drm_device, "kms: the DRM card");
    v.field("connector", connector, "kms: e.g. \"HDMI-A-1\"; \"\": the first connected (its preferred mode)");
    v.field("width", width, "window size", Range{64, 16384});
    v.field("height", height, "", Range{64, 16384});
    v.field("fullscreen", fullscreen, "window: cover the screen");
  }
};

struct DisplayCounters {
  std::uint64_t accepted = 0;    // frames show() took
  std::uint64_t presented = 0;   // frames drawn and swapped / flipped
  std::uint64_t superseded = 0;  // accepted frames replaced by a newer one before their present
  std::uint64_t rejected = 0;    // show() refused: empty or not CV_8UC3, or not Running
  std::uint64_t last_presented = 0;  // sequence number (1 = first accepted) of the last presented frame
  std::uint64_t modesets = 0;  // kms: scanouts by drmModeSetCrtc (the first; later ones only where flips fail)
  int surface_width = 0, surface_height = 0;  // what is presented into (window or mode)
};

class DisplaySink {
 public:
  virtual ~DisplaySink() = default;
  DisplaySink(const DisplaySink&) = delete;
  DisplaySink& operator=(const DisplaySink&) = delete;

  // Copies `bgr` (CV_8UC3) for the present thread and returns at once; false when
  // refused (wrong type, or the sink is no longer Running).
  virtual bool show(const cv::Mat& bgr) = 0;
  virtual DisplayCounters counters() const = 0;
  // DeviceState::Running (presenting), Closed (the window was closed:
  // WM_DELETE_WINDOW, destroyed) or Lost (the X connection or the DRM device
  // failed); frames are refused unless Running. `reason` says why.
  virtual DeviceStatus status() const = 0;
  // Waits until every accepted frame was presented or superseded (or the sink
  // stopped running): the end of a run, before its counters are reported.
  // False on timeout.
  virtual bool drain(std::chrono::milliseconds timeout) = 0;
  // "window :0 1280x720" / "kms /dev/dri/card0 Virtual-1 1024x768@60", plus the GL renderer.
  virtual std::string description() const = 0;

 protected:
  DisplaySink() = default;
};

// Opens the display that `options.kind` names; throws DisplayError on failure.
std::unique_ptr<DisplaySink> openDisplay(const DisplayOptions& options);

// The destination rectangle of a `src_w`×`src_h` image fitted into `dst_w`×`dst_h`
// with its aspect ratio kept and centred (letterbox or pillarbox), in pixels from
// the top-left corner.
struct FitRect {
  int x = 0, y = 0, width = 0, height = 0;
};
FitRect fitPreservingAspect(int src_w, int src_h, int dst_w, int dst_h);

}  // namespace carmd
