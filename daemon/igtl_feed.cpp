#include "daemon/igtl_feed.hpp"

#include <sys/eventfd.h>
#include <unistd.h>

#include <cstring>
#include <stdexcept>

namespace carmd {

IgtlFeed::IgtlFeed() : event_fd_(eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC)) {
  if (event_fd_ < 0) throw std::runtime_error(std::string("eventfd: ") + std::strerror(errno));
}

IgtlFeed::~IgtlFeed() { ::close(event_fd_); }

void IgtlFeed::runStarted(const VesselModel& model) {
  auto copy = std::make_shared<const VesselModel>(model);
  std::lock_guard lock(mutex_);
  model_ = std::move(copy);
}

bool IgtlFeed::imageDue(TimeNs now_ns) const {
  return connected() &&
         now_ns - last_image_ns_.load(std::memory_order_relaxed) >= image_period_ns_.load(std::memory_order_relaxed);
}

void IgtlFeed::wake() {
  const std::uint64_t one = 1;
  [[maybe_unused]] const ssize_t n = ::write(event_fd_, &one, sizeof one);  // EAGAIN: already signalled
}

void IgtlFeed::offer(const FrameRecord& record) {
  records_.publish(record);
  wake();
}

void IgtlFeed::offer(IgtlPictures pictures, TimeNs now_ns) {
  last_image_ns_.store(now_ns, std::memory_order_relaxed);
  records_.publish(pictures.record);
  pictures_.publish(std::move(pictures));
  wake();
}

IgtlTake IgtlFeed::take() {
  std::uint64_t count = 0;
  [[maybe_unused]] const ssize_t n = ::read(event_fd_, &count, sizeof count);
  return {records_.take(), pictures_.take()};
}

std::shared_ptr<const VesselModel> IgtlFeed::model() const {
  std::lock_guard lock(mutex_);
  return model_;
}

void IgtlFeed::setWanted(int clients, double image_fps, bool fluoro) {
  image_period_ns_.store(periodFromRateNs(image_fps), std::memory_order_relaxed);
  fluoro_.store(fluoro, std::memory_order_relaxed);
  clients_.store(clients, std::memory_order_relaxed);
}

void IgtlFeed::publish(IgtlStats stats) {
  const MailboxCounters r = records_.counters(), p = pictures_.counters();
  stats.frames_offered = r.published;
  stats.frames_superseded = r.dropped + p.dropped;
  std::lock_guard lock(mutex_);
  stats_ = std::move(stats);
}

IgtlStats IgtlFeed::stats() const {
  std::lock_guard lock(mutex_);
  return stats_;
}

}  // namespace carmd
