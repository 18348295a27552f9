#pragma once
// What a running carmd shares with the surfaces that show and change it (the
// HTTP API and its page, the OpenIGTLink server): the status the loop publishes, the control the loop
// applies, the preview it feeds. Made before the run (so that long start-up
// work is seen too), handed to the loop through RunOptions::live.
#include "daemon/config.hpp"
#include "daemon/igtl_feed.hpp"
#include "daemon/live_control.hpp"
#include "daemon/live_status.hpp"
#include "daemon/preview.hpp"

namespace carmd {

struct Live {
  explicit Live(const Config& config)
      : control(config), preview(config.http.preview_fps, config.http.preview_quality) {
    progress_sink = addProgressSink([this](const ProgressUpdate& u) { status.progress(u); });
  }
  ~Live() { removeProgressSink(progress_sink); }
  Live(const Live&) = delete;
  Live& operator=(const Live&) = delete;

  LiveStatus status;
  LiveControl control;
  PreviewEncoder preview;
  IgtlFeed igtl;  // the OpenIGTLink server's frames and its clients' counters
  int progress_sink = 0;  // long work's progress, into `status`
};

}  // namespace carmd
