#pragma once
// What the suite's kernel offers carmd right now: V4L2 capture/output nodes
// (VIDIOC_QUERYCAP), HID devices (hidapi, hidraw backend) and USB devices
// (libusb). A bench tester's first question when a device "does nothing".
#include <cstdint>
#include <string>
#include <vector>

#include "drivers/hid_device_info.hpp"

namespace carmd::drivers {

struct V4l2Node {
  std::string path;
  std::string card;
  std::string driver;
  std::string bus_info;
  bool capture = false;
  bool output = false;
  bool streaming = false;
};

using HidNode = HidDeviceInfo;  // the mirror source's enumeration, listed as is

struct UsbNode {
  std::uint8_t bus = 0;
  std::uint8_t address = 0;
  std::uint16_t vendor_id = 0;
  std::uint16_t product_id = 0;
};

struct DeviceInventory {
  std::vector<V4l2Node> v4l2;
  std::vector<HidNode> hid;
  std::vector<UsbNode> usb;
  std::vector<std::string> problems;  // e.g. "libusb: no USB support in this kernel"
};

DeviceInventory takeDeviceInventory();

}  // namespace carmd::drivers
