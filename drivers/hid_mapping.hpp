#pragma once
// From decoded HID reports to mirror input (§2.2: the mirror orbits the spot of interest
// and stays aligned to it unless tilted; §2.4/§2.5: colour encoding and ROI): the device
// class a descriptor describes, a plain configurable mapping with defaults per class, and a
// small stateful mapper (button edges, baselines of absolute axes) per device.
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "core/mirror_controller.hpp"
#include "core/time.hpp"
#include "drivers/hid_descriptor.hpp"

namespace carmd::drivers {

enum class HidDeviceClass : std::uint8_t {
  Unknown,           // nothing carmd can move the mirror with (keyboard, vendor-only)
  Mouse,             // relative X/Y (+ buttons, wheel) in a Mouse/Pointer collection
  WirelessReceiver,  // a mouse behind a 2.4 GHz receiver (mouse + consumer/keyboard collections)
  JogShuttle,        // jog wheel and/or spring-loaded shuttle ring (Generic Desktop Dial)
  SixDofMouse,       // X/Y/Z/Rx/Ry/Rz axes (SpaceMouse and other multi-axis controllers)
};
const char* toString(HidDeviceClass c);
bool parseHidDeviceClass(const std::string& name, HidDeviceClass& out);  // the toString() names

struct HidClassification {
  HidDeviceClass device_class = HidDeviceClass::Unknown;
  std::string reason;  // what in the descriptor (or name) decided it
};

// The descriptor decides the kind of controls. A receiver's descriptor is that of a
// composite mouse (report IDs, mouse + consumer collections), so telling the two apart
// takes the product name where there is one ("Receiver", "Transceiver", "Dongle",
// "Unifying", "Wireless", "Nano"); without a name a receiver classifies as Mouse.
HidClassification classifyHidDevice(const HidReportDescriptor& descriptor, const std::string& product_name = {});

// Which control does what, and the gains. Buttons are Button page numbers (1 = left or
// primary, 2 = right, 3 = middle, 4/5 = side buttons); 0 leaves an action unassigned.
// Defaults per class come from defaultHidMirrorMapping(); every field may be overridden
// from the configuration.
struct HidMirrorMapping {
  HidDeviceClass device_class = HidDeviceClass::Mouse;

  // Mouse: motion orbits while `orbit_button` is held (0: motion always orbits).
  std::uint16_t orbit_button = 1;
  // Held: mouse motion tilts and the wheel resizes; jog tilts (yaw), shuttle tilts (pitch).
  std::uint16_t adjust_button = 2;
  // Held (jog/shuttle): jog changes the distance, shuttle the size.
  std::uint16_t size_button = 0;
  std::uint16_t snap_align_button = 3;     // press: re-align to the spot of interest
  std::uint16_t next_encoding_button = 4;  // press: RGB -> RB -> HSI -> GRAY
  std::uint16_t toggle_roi_button = 5;     // press: ROI sphere on/off

  // Mouse X/Y counts; jog steps use these too.
  double orbit_deg_per_count = 0.25;  // azimuth per X count, elevation per Y count
  double tilt_deg_per_count = 0.25;   // yaw per X count, pitch per Y count
  double distance_mm_per_step = 2.0;  // per wheel detent (or jog step with size_button)
  double resize_mm_per_step = 1.0;    // per wheel detent with adjust_button held
  // Wheel counts per detent: 1 for a plain wheel; a high-resolution wheel reports its
  // Resolution Multiplier's worth per detent (see defaultHidMirrorMapping).
  double wheel_counts_per_detent = 1.0;
  // HID Y grows towards the user: pushing the mouse away (Y < 0) raises the mirror.
  bool invert_y = true;

  // Jog/shuttle: elevation (or pitch, or size) per step the shuttle ring turns further away
  // from its centre; turning back towards the centre does nothing, so letting the spring
  // return the ring keeps the mirror where it is.
  double shuttle_deg_per_step = 2.0;

  // 6-DoF: per report at full deflection (a SpaceMouse reports ~60 Hz while deflected);
  // deflections under `six_dof_deadzone` (fraction of full scale) count as zero.
  double six_dof_deadzone = 0.1;
  double six_dof_orbit_deg = 1.0;    // X -> azimuth, -Y -> elevation
  double six_dof_tilt_deg = 0.5;     // Ry -> yaw, Rx -> pitch
  double six_dof_distance_mm = 2.0;  // -Z (lift the cap) -> further away
  double six_dof_resize_mm = 1.0;    // Rz (twist) -> size
};

// Defaults per class. Mouse / receiver: left drag orbits, right drag tilts, wheel changes
// the distance (with right held: the size), middle snaps, side buttons 4/5 cycle the
// encoding / toggle the ROI. Where the descriptor declares a Resolution Multiplier feature
// the wheel is taken as high-resolution: Linux (hid-input, since 5.0) sets the multiplier
// to its maximum, so a detent reports the multiplier's physical maximum in counts.
// Jog/shuttle (ShuttleXpress-like, 5 buttons): jog orbits the azimuth, shuttle steps the
// elevation; 1 snap, 2 next encoding, 3 ROI, 4 adjust (tilt), 5 size. 6-DoF: the cap moves
// the mirror (see the six_dof_* gains); 1 snap, 2 next encoding, 3 ROI.
HidMirrorMapping defaultHidMirrorMapping(HidDeviceClass device_class, const HidReportDescriptor* descriptor = nullptr);

// Per-device state between reports: which buttons are held (only the buttons a report
// carries are updated from it) and the last value of absolute axes (a jog wheel counter).
class HidMirrorMapper {
 public:
  explicit HidMirrorMapper(HidMirrorMapping mapping);

  // The mirror input one decoded input report produces (none for a report that failed
  // to decode). Button actions fire on press edges only.
  std::vector<MirrorInput> map(const HidDecodedReport& report, TimeNs t_ns);
  // Forget held buttons and axis baselines (the device was reconnected).
  void reset();

  const HidMirrorMapping& mapping() const { return mapping_; }
  bool buttonHeld(std::uint16_t button) const;

 private:
  struct Axes;
  void mapPointer(const Axes& axes, bool adjust, TimeNs t, std::vector<MirrorInput>& out) const;
  void mapJogShuttle(const Axes& axes, bool adjust, bool size, TimeNs t, std::vector<MirrorInput>& out);
  void mapSixDof(const Axes& axes, TimeNs t, std::vector<MirrorInput>& out) const;

  HidMirrorMapping mapping_;
  std::uint64_t buttons_ = 0;  // bit n-1: Button n (1..64) held
  std::optional<std::int64_t> last_jog_;
  std::optional<std::int64_t> last_shuttle_;
  std::optional<std::int64_t> last_abs_x_;
  std::optional<std::int64_t> last_abs_y_;
};

}  // namespace carmd::drivers
