#pragma once
// What the frame loop and the OpenIGTLink server share (daemon/igtl_server.hpp):
// the loop offers each plane-A frame's record into a newest-wins slot and, at
// most image_fps, a copy of its pictures with their record into another (so a
// record without pictures never replaces pictures not yet sent), and wakes the server
// through an eventfd; the server packs and sends on its own thread and publishes
// its clients' counters here for the status API. With no client connected the
// loop pays one atomic load per frame.
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "core/image.hpp"
#include "core/mailbox.hpp"
#include "core/vessel_model.hpp"
#include "daemon/frame_record.hpp"

namespace carmd {

// A frame's pictures and the record they were drawn with.
struct IgtlPictures {
  FrameRecord record;
  cv::Mat bgr;    // the composited frame
  GreyImage raw;  // the raw frame (empty unless send_fluoro)
};

struct IgtlTake {
  std::optional<FrameRecord> record;
  std::optional<IgtlPictures> pictures;
};

struct IgtlClientStats {
  std::string peer;  // "127.0.0.1:40312"
  TimeNs t_connected_ns = 0;
  std::uint64_t messages_sent = 0, bytes_sent = 0;
  std::uint64_t dropped = 0;  // replaced in the queue by a newer message of the same stream
  std::uint64_t received = 0, unknown = 0, crc_errors = 0, malformed = 0;
  std::size_t queued = 0;
  bool images = true, transforms = true;  // streaming (STT_/STP_)
};

struct IgtlStats {
  bool listening = false;
  int port = 0;
  std::vector<IgtlClientStats> clients;
  std::uint64_t accepted = 0, refused = 0, closed_clients = 0;  // closed: by the client
  std::uint64_t dropped_clients = 0;  // by carmd: dead, stuck, oversize, or a socket error
  std::uint64_t frames_offered = 0, frames_superseded = 0;       // records and pictures replaced before the server took them
};

class IgtlFeed {
 public:
  IgtlFeed();
  ~IgtlFeed();
  IgtlFeed(const IgtlFeed&) = delete;
  IgtlFeed& operator=(const IgtlFeed&) = delete;

  // The frame loop.
  void runStarted(const VesselModel& model);  // copied: clients get it after the run too
  bool connected() const { return clients_.load(std::memory_order_relaxed) > 0; }
  // Whether this frame should carry pictures (a client is connected, the rate allows).
  bool imageDue(TimeNs now_ns) const;
  bool fluoroWanted() const { return fluoro_.load(std::memory_order_relaxed); }
  void offer(const FrameRecord& record);
  void offer(IgtlPictures pictures, TimeNs now_ns);  // its record too

  // The server.
  int eventFd() const { return event_fd_; }
  IgtlTake take();  // also clears the eventfd
  std::shared_ptr<const VesselModel> model() const;
  void setWanted(int clients, double image_fps, bool fluoro);
  void publish(IgtlStats stats);

  // The status API.
  IgtlStats stats() const;

 private:
  int event_fd_ = -1;
  std::atomic<int> clients_{0};
  std::atomic<bool> fluoro_{false};
  std::atomic<TimeNs> image_period_ns_{0};
  std::atomic<TimeNs> last_image_ns_{0};
  void wake();
  Mailbox<FrameRecord> records_;
  Mailbox<IgtlPictures> pictures_;
  mutable std::mutex mutex_;
  std::shared_ptr<const VesselModel> model_;
  IgtlStats stats_;
};

}  // namespace carmd
