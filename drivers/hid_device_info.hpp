#pragma once
// One HID interface as hidapi's enumeration reports it: what the mirror source selects
// from (drivers/hid_source.hpp) and what `carmd devices` lists (device_inventory.hpp).
#include <cstdint>
#include <string>
#include <vector>

namespace carmd::drivers {

// hidapi gives one entry per top-level collection, so one path may appear with
// several usages.
struct HidDeviceInfo {
  std::string path;  // /dev/hidrawN with the hidraw backend
  std::uint16_t vendor_id = 0;
  std::uint16_t product_id = 0;
  std::uint16_t usage_page = 0;
  std::uint16_t usage = 0;
  int interface_number = -1;
  std::string manufacturer;
  std::string product;
  std::string serial;
};

// hid_enumerate(0, 0) as HidDeviceInfo; the caller has called hid_init().
std::vector<HidDeviceInfo> enumerateHidDevices();

}  // namespace carmd::drivers
