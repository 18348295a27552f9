# NIfTI volumes through libnifti2 (Debian libnifti2-dev, headers from libniftiio-dev).
# Found by hand: Debian 12's NIFTIConfig.cmake points at /usr/lib/libznz.so.3.0.0, which
# the package installs under the multiarch directory instead.
find_path(CARMD_NIFTI_INCLUDE_DIR nifti2_io.h PATH_SUFFIXES nifti REQUIRED)
find_library(CARMD_NIFTI2_LIBRARY nifti2 REQUIRED)
find_library(CARMD_ZNZ_LIBRARY znz REQUIRED)

add_library(carmd_drivers
  device_inventory.cpp
  # DICOM pixel data decoded once (DCMTK's DicomImage), for XA runs and CT/MR series.
  dicom_pixels.cpp
  xa_run.cpp
  xa_replay.cpp
  replay_time.cpp
  # Video files through FFmpeg (read any codec, write FFV1 in Matroska) and their
  # angulation tracks (JSON lines), replayed as a grabber and a C-arm interface.
  video_file.cpp
  angulation_track.cpp
  video_replay.cpp
  # 3D volumes from files (drivers/volume_io.hpp): one reader per format.
  volume_io.cpp
  volume_common.cpp
  volume_metaimage.cpp
  volume_nrrd.cpp
  volume_nifti.cpp
  volume_dicom_series.cpp
  # C-arm angulation link: our own wire protocol (docs/angulation-protocol.md) over
  # a serial line (termios) or UDP; plain POSIX/Linux APIs.
  angulation_protocol.cpp
  angulation_auth.cpp  # HMAC-SHA256 envelopes and the anti-replay window (OpenSSL libcrypto)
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
  # DICOM networking with the PACS (DCMTK DcmSCU/DcmSCP): C-STORE, C-FIND + C-GET, a
  # C-STORE SCP; a recording as a multi-frame Secondary Capture; the send queue.
  pacs_net.cpp
  pacs_export.cpp
  pacs_queue.cpp
)
# hid_describe.hpp names nlohmann::json in its interface; OpenCV decodes MJPEG grabbers;
# zlib computes the angulation protocol's CRC-32.
target_link_libraries(carmd_drivers PUBLIC carmd_core nlohmann_json::nlohmann_json
                                    PRIVATE PkgConfig::HIDAPI PkgConfig::LIBUSB DCMTK::DCMTK ${OpenCV_LIBS} ZLIB::ZLIB spdlog::spdlog
                                            ${CARMD_NIFTI2_LIBRARY} ${CARMD_ZNZ_LIBRARY} OpenSSL::Crypto PkgConfig::FFMPEG)
target_include_directories(carmd_drivers SYSTEM PRIVATE ${CARMD_NIFTI_INCLUDE_DIR})

