#include "drivers/device_inventory.hpp"

#include <fcntl.h>
#include <hidapi/hidapi.h>
#include <libusb-1.0/libusb.h>
#include <linux/videodev2.h>
#include <sys/ioctl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>

namespace carmd::drivers {
namespace {


std::string fixedString(const __u8* s, size_t n) {
  return std::string(reinterpret_cast<const char*>(s), strnlen(reinterpret_cast<const char*>(s), n));
}

void listV4l2(DeviceInventory& inv) {
  std::error_code ec;
  std::vector<std::string> paths;
  for (const auto& entry : std::filesystem::directory_iterator("/dev", ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("video", 0) == 0) paths.push_back(entry.path().string());
  }
  std::sort(paths.begin(), paths.end());
  for (const auto& path : paths) {
    const int fd = ::open(path.c_str(), O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0) {
      inv.problems.push_back(path + ": " + std::strerror(errno));
      continue;
    }
    v4l2_capability cap{};
    if (::ioctl(fd, VIDIOC_QUERYCAP, &cap) == 0) {
      const __u32 caps = (cap.capabilities & V4L2_CAP_DEVICE_CAPS) ? cap.device_caps : cap.capabilities;
      inv.v4l2.push_back({path, fixedString(cap.card, sizeof cap.card), fixedString(cap.driver, sizeof cap.driver),
                          fixedString(cap.bus_info, sizeof cap.bus_info),
                          (caps & (V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_VIDEO_CAPTURE_MPLANE)) != 0,
                          (caps & (V4L2_CAP_VIDEO_OUTPUT | V4L2_CAP_VIDEO_OUTPUT_MPLANE)) != 0,
                          (caps & V4L2_CAP_STREAMING) != 0});
    } else {
      inv.problems.push_back(path + ": VIDIOC_QUERYCAP: " + std::strerror(errno));
    }
    ::close(fd);
  }
}

void listHid(DeviceInventory& inv) {
  if (hid_init() != 0) {
    inv.problems.push_back("hidapi: hid_init failed");
    return;
  }
  inv.hid = enumerateHidDevices();
  hid_exit();
}

void listUsb(DeviceInventory& inv) {
  libusb_context* ctx = nullptr;
  if (const int rc = libusb_init(&ctx); rc != 0) {
    inv.problems.push_back(std::string("libusb: ") + libusb_strerror(static_cast<libusb_error>(rc)));
    return;
  }
  libusb_device** list = nullptr;
  const ssize_t n = libusb_get_device_list(ctx, &list);
  for (ssize_t i = 0; i < n; ++i) {
    libusb_device_descriptor desc{};
    if (libusb_get_device_descriptor(list[i], &desc) != 0) continue;
    inv.usb.push_back({libusb_get_bus_number(list[i]), libusb_get_device_address(list[i]), desc.idVendor,
                       desc.idProduct});
  }
  if (n >= 0) libusb_free_device_list(list, 1);
  libusb_exit(ctx);
}

}  // namespace

DeviceInventory takeDeviceInventory() {
  DeviceInventory inv;
  listV4l2(inv);
  listHid(inv);
  listUsb(inv);
  return inv;
}

}  // namespace carmd::drivers
