#include "sim/faults.hpp"

#include <algorithm>
#include <fstream>
#include <nlohmann/json.hpp>
#include <stdexcept>

namespace carmd::sim {

FaultSchedule::FaultSchedule(std::vector<FaultWindow> windows) : windows_(std::move(windows)) {
  std::sort(windows_.begin(), windows_.end(),
            [](const FaultWindow& a, const FaultWindow& b) { return a.start_ns < b.start_ns; });
}

FaultSchedule FaultSchedule::load(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path.string() + ": cannot be read");
  const nlohmann::json j = nlohmann::json::parse(in, nullptr, /*allow_exceptions=*/false);
  if (!j.is_object() || !j.contains("faults") || !j["faults"].is_array())
    throw std::runtime_error(path.string() + ": not a fault schedule (an object with a \"faults\" array)");
  std::vector<FaultWindow> windows;
  for (std::size_t i = 0; i < j["faults"].size(); ++i) {
    const nlohmann::json& f = j["faults"][i];
    const bool ok = f.is_object() && f.contains("kind") && f["kind"].is_string() && f.contains("start_ns") &&
                    f["start_ns"].is_number_integer() && f.contains("end_ns") && f["end_ns"].is_number_integer();
    if (!ok || f["end_ns"].get<TimeNs>() < f["start_ns"].get<TimeNs>())
      throw std::runtime_error(path.string() + ": faults[" + std::to_string(i) +
                               "] needs a \"kind\" and integer \"start_ns\" <= \"end_ns\"");
    windows.push_back({f["kind"].get<std::string>(), f["start_ns"].get<TimeNs>(), f["end_ns"].get<TimeNs>()});
  }
  return FaultSchedule(std::move(windows));
}

void FaultSchedule::save(const std::filesystem::path& path) const {
  nlohmann::json faults = nlohmann::json::array();
  for (const FaultWindow& w : windows_) faults.push_back({{"kind", w.kind}, {"start_ns", w.start_ns}, {"end_ns", w.end_ns}});
  const std::filesystem::path tmp = path.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::trunc);
    out << nlohmann::json{{"faults", faults}}.dump(1) << '\n';
    if (!out) throw std::runtime_error(tmp.string() + ": write failed");
  }
  std::filesystem::rename(tmp, path);
}

const FaultWindow* FaultSchedule::active(std::string_view kind, TimeNs t_ns) const {
  // Windows are few per second: the first that starts after t ends the search.
  const auto end = std::upper_bound(windows_.begin(), windows_.end(), t_ns,
                                    [](TimeNs t, const FaultWindow& w) { return t < w.start_ns; });
  for (auto it = windows_.begin(); it != end; ++it)
    if (it->kind == kind && t_ns < it->end_ns) return &*it;
  return nullptr;
}

FaultyFrameSource::FaultyFrameSource(std::unique_ptr<Source<Frame>> inner,
                                     std::shared_ptr<const FaultSchedule> schedule, std::string device,
                                     TimeNs no_signal_after_ns)
    : inner_(std::move(inner)),
      schedule_(std::move(schedule)),
      no_signal_after_ns_(no_signal_after_ns),
      cell_(std::move(device)) {
  cell_.opened();
}

std::optional<Frame> FaultyFrameSource::next() {
  for (;;) {
    std::optional<Frame> frame = inner_->next();
    if (!frame) {
      cell_.set(DeviceState::Closed, "end of the stream");  // after stop(): stays Stopped
      return std::nullopt;
    }
    const TimeNs t = frame->t_capture_ns;
    if (schedule_->active("grabber_unplug", t)) {
      if (!unplugged_) cell_.set(DeviceState::Lost, "unplugged (fault schedule)");
      unplugged_ = true;
      std::lock_guard lock(mutex_);
      ++counters_.lost;
      continue;
    }
    if (unplugged_) {
      unplugged_ = false;
      cell_.opened();  // back: Reopening until this frame is delivered
    }
    if (schedule_->active("grabber_stall", t)) {
      if (t - last_delivered_ns_ >= no_signal_after_ns_ && cell_.state() == DeviceState::Running)
        cell_.set(DeviceState::NoSignal, "no frame (fault schedule: stall)");
      std::lock_guard lock(mutex_);
      ++counters_.lost;
      continue;
    }
    if (schedule_->active("corrupt_frames", t)) {
      frame->corrupt = true;
      // What a torn DMA transfer looks like: every fourth row from another place.
      GreyImage& im = frame->image;
      for (int y = 0; y + 8 < im.height; y += 4)
        std::copy_n(im.pixels.begin() + static_cast<std::ptrdiff_t>(y + 8) * im.width, im.width,
                    im.pixels.begin() + static_cast<std::ptrdiff_t>(y) * im.width);
    }
    {
      std::lock_guard lock(mutex_);
      ++counters_.frames;
      if (frame->corrupt) ++counters_.corrupt;
    }
    last_delivered_ns_ = t;
    if (cell_.state() != DeviceState::Running) cell_.set(DeviceState::Running);
    return frame;
  }
}

void FaultyFrameSource::stop() {
  cell_.set(DeviceState::Stopped);
  inner_->stop();
}

FaultyFrameCounters FaultyFrameSource::counters() const {
  std::lock_guard lock(mutex_);
  return counters_;
}

FaultyMirrorInputSource::FaultyMirrorInputSource(std::unique_ptr<Source<MirrorInput>> inner,
                                                 std::shared_ptr<const FaultSchedule> schedule, std::string device)
    : inner_(std::move(inner)), schedule_(std::move(schedule)), cell_(std::move(device)) {
  cell_.opened();
}

std::optional<MirrorInput> FaultyMirrorInputSource::next() {
  for (;;) {
    std::optional<MirrorInput> input = inner_->next();
    if (!input) {
      cell_.set(DeviceState::Closed, "end of the stream");
      return std::nullopt;
    }
    if (schedule_->active("hid_gone", input->t_ns)) {
      if (!gone_) cell_.set(DeviceState::Lost, "device gone (fault schedule)");
      gone_ = true;
      running_ = false;
      dropped_.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    if (gone_) {
      gone_ = false;
      cell_.opened();
    }
    if (!running_) cell_.set(DeviceState::Running);
    running_ = true;
    return input;
  }
}

void FaultyMirrorInputSource::stop() {
  cell_.set(DeviceState::Stopped);
  inner_->stop();
}

}  // namespace carmd::sim
