#include "drivers/hid_mapping.hpp"

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdlib>

namespace carmd::drivers {
namespace {

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

bool nameSaysReceiver(const std::string& name) {
  const std::string n = lower(name);
  for (const char* word : {"receiver", "transceiver", "dongle", "unifying", "wireless", "nano"})
    if (n.find(word) != std::string::npos) return true;
  return false;
}

const std::array<std::uint32_t, 6> kSixAxes = {hid_usage::kX,  hid_usage::kY,  hid_usage::kZ,
                                               hid_usage::kRx, hid_usage::kRy, hid_usage::kRz};

int sign(std::int64_t v) { return (v > 0) - (v < 0); }

// Steps the shuttle ring turned further from its centre since the last report (signed
// like the position); moving back towards the centre gives 0.
std::int64_t shuttleSteps(std::int64_t before, std::int64_t now) {
  if (now == 0) return 0;
  if (before == 0 || sign(before) != sign(now)) return now;
  if (std::llabs(now) > std::llabs(before)) return now - before;
  return 0;
}

// Change of a wrapping absolute counter (a jog wheel) over its logical range.
std::int64_t wrappedDelta(std::int64_t before, std::int64_t now, const HidField& field) {
  const std::int64_t range = field.logical_max - field.logical_min + 1;
  std::int64_t d = now - before;
  if (range > 1) {
    d %= range;
    if (d >= range / 2) d -= range;
    if (d < -range / 2) d += range;
  }
  return d;
}

// The wheel's Resolution Multiplier: the feature control declared in a logical collection
// that also holds the wheel (HUT 1.3 §4.3.1). Returns its value at the logical maximum.
double wheelResolutionMultiplier(const HidReportDescriptor& d) {
  const HidField* wheel = d.findInput(hid_usage::kWheel);
  if (!wheel) return 1.0;
  for (const auto& r : d.reports()) {
    if (r.type != HidReportType::Feature) continue;
    for (const auto& f : r.fields) {
      if (f.isConstant() || !f.hasUsage(hid_usage::kResolutionMultiplier) || f.collection_path.empty()) continue;
      int scope = f.collection_path.back();
      for (auto it = f.collection_path.rbegin(); it != f.collection_path.rend(); ++it)
        if (d.collections()[static_cast<std::size_t>(*it)].type == HidCollectionType::Logical) {
          scope = *it;
          break;
        }
      if (std::find(wheel->collection_path.begin(), wheel->collection_path.end(), scope) ==
          wheel->collection_path.end())
        continue;
      const bool has_physical = f.physical_min != 0 || f.physical_max != 0;
      const double multiplier = static_cast<double>(has_physical ? f.physical_max : f.logical_max);
      return multiplier >= 1.0 ? multiplier : 1.0;
    }
  }
  return 1.0;
}

}  // namespace

const char* toString(HidDeviceClass c) {
  switch (c) {
    case HidDeviceClass::Unknown:
      return "unknown";
    case HidDeviceClass::Mouse:
      return "mouse";
    case HidDeviceClass::WirelessReceiver:
      return "wireless-receiver";
    case HidDeviceClass::JogShuttle:
      return "jog-shuttle";
    case HidDeviceClass::SixDofMouse:
      return "6dof-mouse";
  }
  return "?";
}

bool parseHidDeviceClass(const std::string& name, HidDeviceClass& out) {
  for (auto c : {HidDeviceClass::Unknown, HidDeviceClass::Mouse, HidDeviceClass::WirelessReceiver,
                 HidDeviceClass::JogShuttle, HidDeviceClass::SixDofMouse}) {
    if (name == toString(c)) {
      out = c;
      return true;
    }
  }
  return false;
}

HidClassification classifyHidDevice(const HidReportDescriptor& d, const std::string& product_name) {
  bool six = true;
  for (std::uint32_t axis : kSixAxes) six = six && d.findInput(axis) != nullptr;
  if (six) return {HidDeviceClass::SixDofMouse, "input axes X, Y, Z, Rx, Ry, Rz"};

  const HidField* x = d.findInput(hid_usage::kX);
  const HidField* y = d.findInput(hid_usage::kY);
  const bool pointer = x && y && x->isRelative() && y->isRelative();
  const HidField* dial = d.findInput(hid_usage::kDial);
  const HidField* wheel = d.findInput(hid_usage::kWheel);
  if (!pointer && dial) return {HidDeviceClass::JogShuttle, "Generic Desktop Dial input without pointer motion"};
  if (!pointer && wheel && d.applicationUsageOf(*wheel) == hid_usage::kConsumerControl)
    return {HidDeviceClass::JogShuttle, "Wheel input in a Consumer Control collection without pointer motion"};
  if (pointer) {
    const std::uint32_t app = d.applicationUsageOf(*x);
    std::string where = app ? " in a " + hidUsageName(app) + " collection" : "";
    if (!product_name.empty() && nameSaysReceiver(product_name))
      return {HidDeviceClass::WirelessReceiver, "relative X/Y" + where + ", product name '" + product_name + "'"};
    return {HidDeviceClass::Mouse, "relative X/Y" + where};
  }
  return {HidDeviceClass::Unknown, "no relative X/Y, Dial or six axes among the inputs"};
}

HidMirrorMapping defaultHidMirrorMapping(HidDeviceClass device_class, const HidReportDescriptor* descriptor) {
  HidMirrorMapping m;
  m.device_class = device_class;
  switch (device_class) {
    case HidDeviceClass::Unknown:
    case HidDeviceClass::Mouse:
    case HidDeviceClass::WirelessReceiver:
      if (descriptor) m.wheel_counts_per_detent = wheelResolutionMultiplier(*descriptor);
      break;
    case HidDeviceClass::JogShuttle:
      m.orbit_button = 0;
      m.snap_align_button = 1;
      m.next_encoding_button = 2;
      m.toggle_roi_button = 3;
      m.adjust_button = 4;
      m.size_button = 5;
      m.orbit_deg_per_count = 2.0;  // per jog step (a ShuttleXpress jog has 10 steps a turn)
      m.tilt_deg_per_count = 2.0;
      m.distance_mm_per_step = 2.0;
      m.resize_mm_per_step = 1.0;
      break;
    case HidDeviceClass::SixDofMouse:
      m.orbit_button = 0;
      m.adjust_button = 0;
      m.snap_align_button = 1;
      m.next_encoding_button = 2;
      m.toggle_roi_button = 3;
      break;
  }
  return m;
}

// The axes of one report, with the fields they came from.
struct HidMirrorMapper::Axes {
  double rel_x = 0.0, rel_y = 0.0, rel_wheel = 0.0, rel_dial = 0.0;
  std::optional<std::int64_t> abs_x, abs_y;
  std::optional<std::int64_t> abs_wheel, abs_dial;
  const HidField* abs_wheel_field = nullptr;
  std::array<double, 6> six{};  // normalised deflection -1..1
  bool any_six = false;
};

HidMirrorMapper::HidMirrorMapper(HidMirrorMapping mapping) : mapping_(mapping) {}

void HidMirrorMapper::reset() {
  buttons_ = 0;
  last_jog_.reset();
  last_shuttle_.reset();
  last_abs_x_.reset();
  last_abs_y_.reset();
}

bool HidMirrorMapper::buttonHeld(std::uint16_t button) const {
  return button >= 1 && button <= 64 && (buttons_ >> (button - 1)) & 1u;
}

std::vector<MirrorInput> HidMirrorMapper::map(const HidDecodedReport& report, TimeNs t) {
  std::vector<MirrorInput> out;
  if (!report.ok() || !report.report) return out;
  const auto& fields = report.report->fields;

  // Buttons this report carries: only those are updated from it (a receiver's consumer
  // report says nothing about the mouse buttons).
  auto bit = [](std::uint32_t usage) -> std::uint64_t {
    const std::uint16_t id = hidUsageId(usage);
    return hidUsagePage(usage) == hid_page::kButton && id >= 1 && id <= 64 ? 1ull << (id - 1) : 0;
  };
  std::uint64_t covered = 0;
  for (const auto& f : fields) {
    if (f.isConstant()) continue;
    for (const auto& r : f.usages) {
      if (hidUsagePage(r.first) != hid_page::kButton) continue;
      const std::uint32_t last = std::min<std::uint32_t>(r.last, hidUsage(hid_page::kButton, 64));
      for (std::uint32_t u = r.first; u <= last; ++u) covered |= bit(u);
    }
  }
  std::uint64_t held = 0;
  for (const auto& v : report.values)
    if (v.in_range && (v.array || v.value != 0)) held |= bit(v.usage);
  const std::uint64_t now = (buttons_ & ~covered) | held;
  const std::uint64_t pressed = now & ~buttons_;
  buttons_ = now;
  auto pressedNow = [&](std::uint16_t b) { return b >= 1 && b <= 64 && ((pressed >> (b - 1)) & 1u); };
  if (pressedNow(mapping_.snap_align_button)) out.push_back({t, MirrorAction::SnapAlign, 0.0, 0.0});
  if (pressedNow(mapping_.next_encoding_button)) out.push_back({t, MirrorAction::NextEncoding, 0.0, 0.0});
  if (pressedNow(mapping_.toggle_roi_button)) out.push_back({t, MirrorAction::ToggleRoi, 0.0, 0.0});

  Axes axes;
  for (const auto& v : report.values) {
    if (v.array || !v.in_range) continue;
    const HidField& f = fields[v.field_index];
    const double value = static_cast<double>(v.value);
    const bool relative = f.isRelative();
    switch (v.usage) {
      case hid_usage::kX:
        if (relative)
          axes.rel_x += value;
        else
          axes.abs_x = v.value;
        break;
      case hid_usage::kY:
        if (relative)
          axes.rel_y += value;
        else
          axes.abs_y = v.value;
        break;
      case hid_usage::kWheel:
        if (relative) {
          axes.rel_wheel += value;
        } else {
          axes.abs_wheel = v.value;
          axes.abs_wheel_field = &f;
        }
        break;
      case hid_usage::kDial:
        if (relative)
          axes.rel_dial += value;
        else
          axes.abs_dial = v.value;
        break;
      default:
        break;
    }
    const auto six = std::find(kSixAxes.begin(), kSixAxes.end(), v.usage);
    if (six != kSixAxes.end()) {
      const double full = static_cast<double>(std::max(std::llabs(f.logical_min), std::llabs(f.logical_max)));
      double n = full > 0 ? std::clamp(value / full, -1.0, 1.0) : 0.0;
      if (std::abs(n) < mapping_.six_dof_deadzone) n = 0.0;
      axes.six[static_cast<std::size_t>(six - kSixAxes.begin())] = n;
      axes.any_six = true;
    }
  }

  const bool adjust = buttonHeld(mapping_.adjust_button);
  const bool size = buttonHeld(mapping_.size_button);
  switch (mapping_.device_class) {
    case HidDeviceClass::SixDofMouse:
      mapSixDof(axes, t, out);
      break;
    case HidDeviceClass::JogShuttle:
      mapJogShuttle(axes, adjust, size, t, out);
      break;
    default: {
      // An absolute pointer (tablet-like) moves by the change of its position.
      if (axes.abs_x) {
        if (last_abs_x_) axes.rel_x += static_cast<double>(*axes.abs_x - *last_abs_x_);
        last_abs_x_ = axes.abs_x;
      }
      if (axes.abs_y) {
        if (last_abs_y_) axes.rel_y += static_cast<double>(*axes.abs_y - *last_abs_y_);
        last_abs_y_ = axes.abs_y;
      }
      mapPointer(axes, adjust, t, out);
      break;
    }
  }
  return out;
}

void HidMirrorMapper::mapPointer(const Axes& axes, bool adjust, TimeNs t, std::vector<MirrorInput>& out) const {
  const double y = mapping_.invert_y ? -axes.rel_y : axes.rel_y;
  if (axes.rel_x != 0.0 || y != 0.0) {
    if (adjust) {
      out.push_back({t, MirrorAction::Tilt, axes.rel_x * mapping_.tilt_deg_per_count, y * mapping_.tilt_deg_per_count});
    } else if (mapping_.orbit_button == 0 || buttonHeld(mapping_.orbit_button)) {
      out.push_back(
          {t, MirrorAction::Orbit, axes.rel_x * mapping_.orbit_deg_per_count, y * mapping_.orbit_deg_per_count});
    }
  }
  if (axes.rel_wheel != 0.0 && mapping_.wheel_counts_per_detent > 0.0) {
    const double detents = axes.rel_wheel / mapping_.wheel_counts_per_detent;
    if (adjust)
      out.push_back({t, MirrorAction::Resize, detents * mapping_.resize_mm_per_step, 0.0});
    else
      out.push_back({t, MirrorAction::Distance, detents * mapping_.distance_mm_per_step, 0.0});
  }
}

void HidMirrorMapper::mapJogShuttle(const Axes& axes, bool adjust, bool size, TimeNs t, std::vector<MirrorInput>& out) {
  // Jog: a relative wheel or dial, or an absolute wrapping counter.
  double jog = axes.rel_wheel + axes.rel_dial;
  if (axes.abs_wheel) {
    if (last_jog_) jog += static_cast<double>(wrappedDelta(*last_jog_, *axes.abs_wheel, *axes.abs_wheel_field));
    last_jog_ = axes.abs_wheel;
  }
  double shuttle = 0.0;
  if (axes.abs_dial) {
    shuttle = static_cast<double>(shuttleSteps(last_shuttle_.value_or(0), *axes.abs_dial));
    last_shuttle_ = axes.abs_dial;
  }
  if (size) {
    if (jog != 0.0) out.push_back({t, MirrorAction::Distance, jog * mapping_.distance_mm_per_step, 0.0});
    if (shuttle != 0.0) out.push_back({t, MirrorAction::Resize, shuttle * mapping_.resize_mm_per_step, 0.0});
  } else if (adjust) {
    if (jog != 0.0 || shuttle != 0.0)
      out.push_back(
          {t, MirrorAction::Tilt, jog * mapping_.tilt_deg_per_count, shuttle * mapping_.shuttle_deg_per_step});
  } else if (jog != 0.0 || shuttle != 0.0) {
    out.push_back(
        {t, MirrorAction::Orbit, jog * mapping_.orbit_deg_per_count, shuttle * mapping_.shuttle_deg_per_step});
  }
}

void HidMirrorMapper::mapSixDof(const Axes& axes, TimeNs t, std::vector<MirrorInput>& out) const {
  if (!axes.any_six) return;
  const auto& s = axes.six;  // X Y Z Rx Ry Rz
  const double y = mapping_.invert_y ? -s[1] : s[1];
  if (s[0] != 0.0 || y != 0.0)
    out.push_back({t, MirrorAction::Orbit, s[0] * mapping_.six_dof_orbit_deg, y * mapping_.six_dof_orbit_deg});
  if (s[3] != 0.0 || s[4] != 0.0)
    out.push_back({t, MirrorAction::Tilt, s[4] * mapping_.six_dof_tilt_deg, s[3] * mapping_.six_dof_tilt_deg});
  if (s[2] != 0.0) out.push_back({t, MirrorAction::Distance, -s[2] * mapping_.six_dof_distance_mm, 0.0});
  if (s[5] != 0.0) out.push_back({t, MirrorAction::Resize, s[5] * mapping_.six_dof_resize_mm, 0.0});
}

}  // namespace carmd::drivers
