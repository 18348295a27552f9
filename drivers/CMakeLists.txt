add_library(carmd_drivers
  device_inventory.cpp
  xa_run.cpp
  xa_replay.cpp
  # C-arm angulation link: our own wire protocol (docs/angulation-protocol.md) over
  # a serial line (termios) or UDP; plain POSIX/Linux APIs.
  angulation_protocol.cpp
  angulation_clock.cpp
  angulation_link.cpp
  angulation_sender.cpp
  raw_serial.cpp
  # HID mirror control: descriptor parser, hid-recorder reader, mapping, hidapi source.
  hid_descriptor.cpp
  hid_recording.cpp
  hid_mapping.cpp
  hid_source.cpp
  hid_describe.cpp
  # V4L2 frame grabber capture and V4L2 output (e.g. v4l2loopback).
  v4l2_capture.cpp
  v4l2_output.cpp
)
# hid_describe.hpp names nlohmann::json in its interface; OpenCV decodes MJPEG grabbers.
target_link_libraries(carmd_drivers PUBLIC carmd_core nlohmann_json::nlohmann_json
                                    PRIVATE PkgConfig::HIDAPI PkgConfig::LIBUSB DCMTK::DCMTK ${OpenCV_LIBS})

