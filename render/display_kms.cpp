// The kiosk display: fullscreen on a DRM/KMS connector without an X server. GBM
// allocates the scanout buffers, EGL (EGL_PLATFORM_GBM_KHR) renders into them, and
// each frame is scanned out with drmModePageFlip (waiting for its event), falling
// back to drmModeSetCrtc where the driver refuses flips. The CRTC's previous
// configuration (e.g. the text console) is restored on close.
#include "render/display_internal.hpp"

#include <fcntl.h>
#include <gbm.h>
#include <poll.h>
#include <unistd.h>
#include <xf86drm.h>
#include <xf86drmMode.h>

#include <cerrno>
#include <cstring>
#include <memory>

namespace carmd::display_detail {
namespace {

std::string errnoText(int e) { return std::strerror(e); }

class UniqueFd {
 public:
  explicit UniqueFd(int fd = -1) : fd_(fd) {}
  ~UniqueFd() {
    if (fd_ >= 0) ::close(fd_);
  }
  UniqueFd(const UniqueFd&) = delete;
  UniqueFd& operator=(const UniqueFd&) = delete;
  int get() const { return fd_; }
  void reset(int fd) {
    if (fd_ >= 0) ::close(fd_);
    fd_ = fd;
  }

 private:
  int fd_;
};

template <class T, void (*Free)(T*)>
struct Deleter {
  void operator()(T* p) const { Free(p); }
};
using Resources = std::unique_ptr<drmModeRes, Deleter<drmModeRes, drmModeFreeResources>>;
using Connector = std::unique_ptr<drmModeConnector, Deleter<drmModeConnector, drmModeFreeConnector>>;
using Encoder = std::unique_ptr<drmModeEncoder, Deleter<drmModeEncoder, drmModeFreeEncoder>>;
using Crtc = std::unique_ptr<drmModeCrtc, Deleter<drmModeCrtc, drmModeFreeCrtc>>;
using GbmDevice = std::unique_ptr<gbm_device, Deleter<gbm_device, gbm_device_destroy>>;
using GbmSurface = std::unique_ptr<gbm_surface, Deleter<gbm_surface, gbm_surface_destroy>>;

std::string connectorName(const drmModeConnector& c) {
  const char* type = drmModeGetConnectorTypeName(c.connector_type);
  return std::string(type ? type : "Unknown") + "-" + std::to_string(c.connector_type_id);
}

const char* connectionText(drmModeConnection c) {
  switch (c) {
    case DRM_MODE_CONNECTED: return "connected";
    case DRM_MODE_DISCONNECTED: return "disconnected";
    default: return "unknown";
  }
}

// The DRM framebuffer of a GBM buffer, made once and removed when GBM frees the buffer.
struct FbData {
  int fd;
  uint32_t id;
};
void destroyFb(gbm_bo*, void* data) {
  auto* fb = static_cast<FbData*>(data);
  if (fb->id) drmModeRmFB(fb->fd, fb->id);
  delete fb;
}

class KmsSink final : public ThreadedSink {
 public:
  explicit KmsSink(const DisplayOptions& o);
  ~KmsSink() override;

 private:
  void threadBegin() override { egl_->makeCurrent(); }
  void threadEnd() override { egl_->release(); }
  void present(const cv::Mat& bgr) override;
  void poll() override {}  // hotplug would come through udev; a failing flip reports loss
  // Draws, swaps and scans out; "" on success, else what failed.
  std::string scanout(const cv::Mat& bgr);
  uint32_t framebuffer(gbm_bo* bo, std::string& why);

  std::string path_, conn_name_;
  UniqueFd fd_;  // declared first: the last to go
  uint32_t connector_id_ = 0, crtc_id_ = 0;
  drmModeModeInfo mode_{};
  Crtc saved_crtc_;
  GbmDevice gbm_;
  GbmSurface surface_;
  std::unique_ptr<EglWindow> egl_;
  FrameDrawer drawer_;
  gbm_bo* shown_ = nullptr;  // locked front buffer on screen now
  bool crtc_set_ = false, flips_ok_ = true;
};

KmsSink::KmsSink(const DisplayOptions& o) : ThreadedSink(o.max_fps), path_(o.drm_device) {
  const std::string what = "kms display " + path_;
  int raw = ::open(path_.c_str(), O_RDWR | O_CLOEXEC);
  if (raw < 0) throw DisplayError(what + ": cannot open the DRM device: " + errnoText(errno));
  fd_.reset(raw);
  const UniqueFd& fd = fd_;
  Resources res(drmModeGetResources(fd.get()));
  if (!res) throw DisplayError(what + ": not a DRM/KMS device (drmModeGetResources: " + errnoText(errno) + ")");

  // The connector: the named one, else the first connected one with a mode.
  Connector conn;
  std::string seen;
  for (int i = 0; i < res->count_connectors && !conn; ++i) {
    Connector c(drmModeGetConnector(fd.get(), res->connectors[i]));
    if (!c) continue;
    const std::string name = connectorName(*c);
    seen += (seen.empty() ? "" : ", ") + name + " " + connectionText(c->connection);
    const bool wanted = o.connector.empty() ? c->connection == DRM_MODE_CONNECTED : name == o.connector;
    if (wanted) conn = std::move(c);
  }
  if (!conn) {
    if (!o.connector.empty()) throw DisplayError(what + ": no connector " + o.connector + " (found: " + (seen.empty() ? "none" : seen) + ")");
    throw DisplayError(what + ": no connected connector (found: " + (seen.empty() ? "none" : seen) + ")");
  }
  conn_name_ = connectorName(*conn);
  if (conn->connection != DRM_MODE_CONNECTED || conn->count_modes < 1)
    throw DisplayError(what + ": connector " + conn_name_ + " is " + connectionText(conn->connection) + " with " +
                       std::to_string(conn->count_modes) + " mode(s)");
  mode_ = conn->modes[0];
  for (int i = 0; i < conn->count_modes; ++i)
    if (conn->modes[i].type & DRM_MODE_TYPE_PREFERRED) {
      mode_ = conn->modes[i];
      break;
    }
  connector_id_ = conn->connector_id;

  // The CRTC: the one driving the connector now, else the first its encoders can use.
  if (conn->encoder_id) {
    Encoder enc(drmModeGetEncoder(fd.get(), conn->encoder_id));
    if (enc) crtc_id_ = enc->crtc_id;
  }
  for (int e = 0; e < conn->count_encoders && !crtc_id_; ++e) {
    Encoder enc(drmModeGetEncoder(fd.get(), conn->encoders[e]));
    if (!enc) continue;
    for (int c = 0; c < res->count_crtcs; ++c)
      if (enc->possible_crtcs & (1u << c)) {
        crtc_id_ = res->crtcs[c];
        break;
      }
  }
  if (!crtc_id_) throw DisplayError(what + ": no CRTC can drive connector " + conn_name_);
  saved_crtc_.reset(drmModeGetCrtc(fd.get(), crtc_id_));

  gbm_.reset(gbm_create_device(fd.get()));
  if (!gbm_) throw DisplayError(what + ": gbm_create_device failed: " + errnoText(errno));
  surface_.reset(gbm_surface_create(gbm_.get(), mode_.hdisplay, mode_.vdisplay, GBM_FORMAT_XRGB8888,
                                    GBM_BO_USE_SCANOUT | GBM_BO_USE_RENDERING));
  if (!surface_) throw DisplayError(what + ": gbm_surface_create " + std::to_string(mode_.hdisplay) + "x" +
                                    std::to_string(mode_.vdisplay) + " XRGB8888 failed: " + errnoText(errno));

  const char* ext = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  const std::string client = ext ? ext : "";
  if (client.find("EGL_KHR_platform_gbm") == std::string::npos && client.find("EGL_MESA_platform_gbm") == std::string::npos)
    throw DisplayError(what + ": EGL offers no GBM platform (EGL_KHR_platform_gbm missing)");
  auto get_display = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(eglGetProcAddress("eglGetPlatformDisplayEXT"));
  if (!get_display) throw DisplayError(what + ": eglGetPlatformDisplayEXT missing");
  egl_ = std::make_unique<EglWindow>(get_display(EGL_PLATFORM_GBM_KHR, gbm_.get(), nullptr), what);
  // The config must render in the surface's own pixel format.
  EGLConfig config = egl_->chooseConfig([](EGLDisplay d, EGLConfig c) {
    EGLint id = 0;
    return eglGetConfigAttrib(d, c, EGL_NATIVE_VISUAL_ID, &id) && uint32_t(id) == GBM_FORMAT_XRGB8888;
  });
  egl_->create(config, surface_.get());
  egl_->makeCurrent();
  drawer_.init();
  // A black first frame with the mode set: not being DRM master shows up here.
  const std::string why = scanout(cv::Mat());
  if (!why.empty()) {
    egl_->release();
    throw DisplayError(what + ": " + why);
  }
  description_ = "kms " + path_ + " " + conn_name_ + " " + std::to_string(mode_.hdisplay) + "x" +
                 std::to_string(mode_.vdisplay) + "@" + std::to_string(mode_.vrefresh) + " (" + drawer_.renderer() + ")";
  egl_->release();
  setSurfaceSize(mode_.hdisplay, mode_.vdisplay);
  start();
}

KmsSink::~KmsSink() {
  stop();
  // Give the CRTC back as it was (the console), then free the buffer it showed.
  if (crtc_set_ && saved_crtc_) {
    drmModeSetCrtc(fd_.get(), saved_crtc_->crtc_id, saved_crtc_->buffer_id, saved_crtc_->x, saved_crtc_->y,
                   &connector_id_, 1, saved_crtc_->mode_valid ? &saved_crtc_->mode : nullptr);
  }
  if (shown_) gbm_surface_release_buffer(surface_.get(), shown_);
}

uint32_t KmsSink::framebuffer(gbm_bo* bo, std::string& why) {
  if (auto* fb = static_cast<FbData*>(gbm_bo_get_user_data(bo))) return fb->id;
  const uint32_t w = gbm_bo_get_width(bo), h = gbm_bo_get_height(bo);
  uint32_t handles[4] = {gbm_bo_get_handle(bo).u32}, strides[4] = {gbm_bo_get_stride(bo)}, offsets[4] = {};
  uint32_t id = 0;
  if (drmModeAddFB2(fd_.get(), w, h, gbm_bo_get_format(bo), handles, strides, offsets, &id, 0) != 0) {
    // Older drivers take only the legacy depth/bpp form.
    if (drmModeAddFB(fd_.get(), w, h, 24, 32, strides[0], handles[0], &id) != 0) {
      why = "drmModeAddFB: " + errnoText(errno);
      return 0;
    }
  }
  gbm_bo_set_user_data(bo, new FbData{fd_.get(), id}, destroyFb);
  return id;
}

std::string KmsSink::scanout(const cv::Mat& bgr) {
  drawer_.draw(bgr, mode_.hdisplay, mode_.vdisplay);
  if (!egl_->swap()) return "eglSwapBuffers: " + eglErrorText();
  gbm_bo* bo = gbm_surface_lock_front_buffer(surface_.get());
  if (!bo) return "gbm_surface_lock_front_buffer failed";
  std::string why;
  const uint32_t fb = framebuffer(bo, why);
  if (!fb) {
    gbm_surface_release_buffer(surface_.get(), bo);
    return why;
  }
  bool flipped = false;
  if (crtc_set_ && flips_ok_) {
    bool pending = true;
    if (drmModePageFlip(fd_.get(), crtc_id_, fb, DRM_MODE_PAGE_FLIP_EVENT, &pending) == 0) {
      // Wait for the flip: until then the previous buffer is still being scanned out.
      drmEventContext ev{};
      ev.version = 2;
      ev.page_flip_handler = [](int, unsigned, unsigned, unsigned, void* data) { *static_cast<bool*>(data) = false; };
      while (pending) {
        pollfd p{fd_.get(), POLLIN, 0};
        const int r = ::poll(&p, 1, 1000);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) {
          gbm_surface_release_buffer(surface_.get(), bo);
          return "page flip on " + conn_name_ + ": no completion event within 1 s";
        }
        drmHandleEvent(fd_.get(), &ev);
      }
      flipped = true;
    } else if (errno == EACCES || errno == EPERM) {
      gbm_surface_release_buffer(surface_.get(), bo);
      return "drmModePageFlip: " + errnoText(errno) + " (lost DRM master to another client?)";
    } else {
      flips_ok_ = false;  // e.g. EINVAL on drivers without flips: set the CRTC per frame
    }
  }
  if (!flipped) {
    if (drmModeSetCrtc(fd_.get(), crtc_id_, fb, 0, 0, &connector_id_, 1, &mode_) != 0) {
      const int e = errno;
      gbm_surface_release_buffer(surface_.get(), bo);
      return "drmModeSetCrtc on " + conn_name_ + ": " + errnoText(e) +
             (e == EACCES || e == EPERM ? " (not DRM master: does an X server or compositor own " + path_ + "?)" : "");
    }
    crtc_set_ = true;
    countModeset();
  }
  if (shown_) gbm_surface_release_buffer(surface_.get(), shown_);
  shown_ = bo;
  return "";
}

void KmsSink::present(const cv::Mat& bgr) {
  const std::string why = scanout(bgr);
  if (!why.empty()) fail(DeviceState::Lost, "kms display " + path_ + ": " + why);
}

}  // namespace

std::unique_ptr<DisplaySink> openKmsDisplay(const DisplayOptions& options) {
  return std::make_unique<KmsSink>(options);
}

}  // namespace carmd::display_detail
