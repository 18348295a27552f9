include(GoogleTest)

# Unit and property tests of the libraries.
add_executable(carmd_unit_tests
  test_geometry.cpp
  test_mirror.cpp
  test_pipeline_parts.cpp
  test_depth_encoding.cpp
  test_phantom.cpp
  test_fluoro.cpp
  test_sim_sources.cpp
  test_volume_io.cpp
  test_compositing.cpp
  test_xa_run.cpp
  test_video.cpp
  test_vtk_centerlines.cpp
  test_refine.cpp
  test_instrument.cpp
  test_worker.cpp
  test_device_status.cpp
  test_progress.cpp
)
target_link_libraries(carmd_unit_tests PRIVATE carmd_core carmd_sim carmd_render carmd_drivers carmd_registration GTest::gtest_main ${OpenCV_LIBS}
                                               ZLIB::ZLIB DCMTK::DCMTK PkgConfig::FFMPEG)
target_compile_definitions(carmd_unit_tests PRIVATE CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
gtest_discover_tests(carmd_unit_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

# The settings table: the default file, every key through --set, file/line/key errors;
# and the raw recording's line formats (daemon/raw_format.hpp).
add_executable(carmd_config_tests test_config.cpp test_raw_format.cpp)
target_link_libraries(carmd_config_tests PRIVATE carmd_daemon GTest::gtest_main)
target_compile_definitions(carmd_config_tests PRIVATE CARMD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(carmd_config_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

# Inputs that once crashed a libFuzzer target (fuzz/, docs/fuzzing.md), run through the
# targets' own harness code (built here without libFuzzer), and the hand-written seeds.
set(CARMD_FUZZ_HARNESSES angulation_serial angulation_udp hid_descriptor hid_recording config xa_run
    volume_metaimage volume_nrrd volume_nifti volume_dicom vtk_legacy vtk_xml igtl http_settings http_mirror
    pacs_received angulation_track raw_recording support)
list(TRANSFORM CARMD_FUZZ_HARNESSES REPLACE "(.+)" "${PROJECT_SOURCE_DIR}/fuzz/fuzz_\\1.cpp")
add_executable(carmd_fuzz_regression_tests test_fuzz_regressions.cpp ${CARMD_FUZZ_HARNESSES})
target_link_libraries(carmd_fuzz_regression_tests PRIVATE carmd_daemon DCMTK::DCMTK GTest::gtest_main)
target_compile_definitions(carmd_fuzz_regression_tests PRIVATE CARMD_FUZZ_NO_MAIN CARMD_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
gtest_discover_tests(carmd_fuzz_regression_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

# The renderer on this machine's EGL/OpenGL (Mesa llvmpipe without a GPU).
add_executable(carmd_render_tests test_render.cpp)
target_link_libraries(carmd_render_tests PRIVATE carmd_core carmd_sim carmd_render GTest::gtest_main)
gtest_discover_tests(carmd_render_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS render TIMEOUT 300)

# End-to-end tests drive the real binary.
add_executable(carmd_e2e_tests test_cli.cpp test_e2e.cpp test_biplane.cpp test_service.cpp test_http.cpp
                               test_raw_replay.cpp)
target_link_libraries(carmd_e2e_tests PRIVATE carmd_core carmd_sim nlohmann_json::nlohmann_json GTest::gtest_main
                                              ${OpenCV_LIBS} PkgConfig::HTTPLIB)
target_compile_definitions(carmd_e2e_tests PRIVATE CARMD_BIN="$<TARGET_FILE:carmd>" CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
add_dependencies(carmd_e2e_tests carmd)
gtest_discover_tests(carmd_e2e_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS e2e TIMEOUT 600)

# OpenIGTLink: golden bytes of every message carmd sends, placement properties and
# the reader's framing (unit); the daemon against the reference library's own
# example client (Debian openigtlink-examples, built here from its source) and a
# Slicer-like client speaking header version 2 (e2e).
add_executable(carmd_igtl_tests test_igtl.cpp)
target_link_libraries(carmd_igtl_tests PRIVATE carmd_daemon OpenIGTLink GTest::gtest_main)
target_include_directories(carmd_igtl_tests SYSTEM PRIVATE ${OpenIGTLink_INCLUDE_DIRS})
gtest_discover_tests(carmd_igtl_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

set(CARMD_IGTL_EXAMPLES /usr/share/doc/openigtlink-examples/examples)
add_executable(igtl_receive_client ${CARMD_IGTL_EXAMPLES}/Receiver/ReceiveClient.cxx)
target_include_directories(igtl_receive_client SYSTEM PRIVATE ${OpenIGTLink_INCLUDE_DIRS})
target_compile_options(igtl_receive_client PRIVATE -w)  # the library's example, as shipped
target_link_libraries(igtl_receive_client PRIVATE OpenIGTLink)
add_executable(carmd_igtl_e2e_tests test_igtl_e2e.cpp)
target_link_libraries(carmd_igtl_e2e_tests PRIVATE carmd_core nlohmann_json::nlohmann_json GTest::gtest_main
                                                   ${OpenCV_LIBS} PkgConfig::HTTPLIB OpenIGTLink)
target_include_directories(carmd_igtl_e2e_tests SYSTEM PRIVATE ${OpenIGTLink_INCLUDE_DIRS})
target_compile_definitions(carmd_igtl_e2e_tests PRIVATE CARMD_BIN="$<TARGET_FILE:carmd>"
                           IGTL_RECEIVE_CLIENT="$<TARGET_FILE:igtl_receive_client>")
add_dependencies(carmd_igtl_e2e_tests carmd igtl_receive_client)
gtest_discover_tests(carmd_igtl_e2e_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS e2e TIMEOUT 600)

# carmd pacs against a real Orthanc (Debian orthanc, started by the test on loopback)
# and carmd's C-STORE SCP fed by DCMTK's storescu; skipped, saying why, without them.
add_executable(carmd_pacs_tests test_pacs.cpp)
target_link_libraries(carmd_pacs_tests PRIVATE carmd_core nlohmann_json::nlohmann_json GTest::gtest_main ${OpenCV_LIBS}
                                               PkgConfig::HTTPLIB DCMTK::DCMTK)
target_compile_definitions(carmd_pacs_tests PRIVATE CARMD_BIN="$<TARGET_FILE:carmd>" CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
add_dependencies(carmd_pacs_tests carmd)
gtest_discover_tests(carmd_pacs_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS e2e TIMEOUT 600)

# C-arm angulation protocol and links (drivers/angulation_*): golden frames, deframer
# robustness, and real pseudo-terminal and loopback UDP links.
add_executable(carmd_angulation_tests test_angulation_link.cpp)
# openpty lives in libutil on glibc < 2.34 (in libc proper since); linking it is harmless.
target_link_libraries(carmd_angulation_tests PRIVATE carmd_drivers carmd_core GTest::gtest_main util)
gtest_discover_tests(carmd_angulation_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

# HID mirror-control driver tests on the real descriptors and recording in shared/data/hid.
add_executable(carmd_hid_tests test_hid.cpp)
target_link_libraries(carmd_hid_tests PRIVATE carmd_drivers carmd_core GTest::gtest_main nlohmann_json::nlohmann_json)
target_compile_definitions(carmd_hid_tests PRIVATE CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
gtest_discover_tests(carmd_hid_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

# V4L2 capture/output drivers: host unit tests, guest tests and the HIL VM.

# Everything testable without a device (label unit).
add_executable(carmd_v4l2_tests test_v4l2.cpp)
target_compile_definitions(carmd_v4l2_tests PRIVATE CARMD_V4L2_UNIT_TESTS)
target_link_libraries(carmd_v4l2_tests PRIVATE carmd_core carmd_drivers GTest::gtest_main ${OpenCV_LIBS})
gtest_discover_tests(carmd_v4l2_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

# Real kernel devices (vivid, v4l2loopback): label hil-guest, run inside the VM
# by the hil test below; on any other machine each test skips saying why.
add_executable(carmd_hil_tests test_v4l2.cpp)
target_compile_definitions(carmd_hil_tests PRIVATE CARMD_V4L2_HIL_TESTS)
target_link_libraries(carmd_hil_tests PRIVATE carmd_core carmd_drivers GTest::gtest_main ${OpenCV_LIBS})
gtest_discover_tests(carmd_hil_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS hil-guest TIMEOUT 300)

# The HIL VM: boots Debian's kernel in qemu over this build dir and runs every
# test labelled hil-guest there (other areas add theirs by that label alone).
# 77 = skipped (no qemu, no kernel packages, no download), with the reason.
add_test(NAME hil_vm
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/vm/run-hil.sh --build-dir ${CMAKE_BINARY_DIR}
          --cache ${CMAKE_BINARY_DIR}/vm-cache --timeout 1500)
set_tests_properties(hil_vm PROPERTIES LABELS hil SKIP_RETURN_CODE 77 TIMEOUT 1800 RUN_SERIAL TRUE)

# The registration benchmark's cases, its quick run and the real-phantom regression.
add_executable(carmd_regbench_tests test_registration_cases.cpp)
target_link_libraries(carmd_regbench_tests PRIVATE carmd_bench carmd_daemon carmd_sim carmd_registration carmd_core
                                                   GTest::gtest_main)
target_compile_definitions(carmd_regbench_tests PRIVATE CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
gtest_discover_tests(carmd_regbench_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit TIMEOUT 600)

# Guest tests of the HIL VM (tests/vm) for the HID mirror control and the C-arm serial
# link, and the host-side feeder the rig connects to the guest's second serial port.
# Label hil-guest: `ctest -L '^hil$'` boots the VM and runs them inside; anywhere else
# each one skips saying why.

# HID devices made through /dev/uhid with the real descriptors of shared/data/hid,
# read back with HidMirrorSource over hidapi-hidraw.
add_executable(carmd_hil_hid_tests test_hil_hid.cpp)
target_link_libraries(carmd_hil_hid_tests PRIVATE carmd_drivers carmd_core GTest::gtest_main)
target_compile_definitions(carmd_hil_hid_tests PRIVATE CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
gtest_discover_tests(carmd_hil_hid_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS hil-guest TIMEOUT 300)

# The host side: carmd's own sender (FdAngulationSender + streamTrajectory) on the Unix
# socket behind the guest's /dev/ttyS1; run-hil.sh starts it from <build>/bin.
add_executable(carmd_hil_angulation_feeder test_hil_angulation.cpp)
target_compile_definitions(carmd_hil_angulation_feeder PRIVATE CARMD_HIL_ANGULATION_FEEDER)
target_link_libraries(carmd_hil_angulation_feeder PRIVATE carmd_drivers carmd_core)

# The guest side: SerialAngulationSource on /dev/ttyS1 (a qemu 16550).
add_executable(carmd_hil_angulation_tests test_hil_angulation.cpp)
target_link_libraries(carmd_hil_angulation_tests PRIVATE carmd_drivers carmd_core GTest::gtest_main)
target_compile_definitions(carmd_hil_angulation_tests PRIVATE CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
# Building the guest tests builds what feeds them.
add_dependencies(carmd_hil_angulation_tests carmd_hil_angulation_feeder)
gtest_discover_tests(carmd_hil_angulation_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS hil-guest TIMEOUT 300)

# The daemon binary on the guest's devices: vivid capture, UDP angulation, and a
# replay written into v4l2loopback captured back (the bench path end to end).
add_executable(carmd_hil_daemon_tests test_hil_daemon.cpp)
target_link_libraries(carmd_hil_daemon_tests PRIVATE carmd_core GTest::gtest_main nlohmann_json::nlohmann_json)
target_compile_definitions(carmd_hil_daemon_tests PRIVATE CARMD_BIN="$<TARGET_FILE:carmd>"
                                                          CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
add_dependencies(carmd_hil_daemon_tests carmd)
gtest_discover_tests(carmd_hil_daemon_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS hil-guest TIMEOUT 300)

# The ITK peer's tests, where registration/itk.cmake built it.
include(${CMAKE_CURRENT_LIST_DIR}/itk.cmake)
# The display sinks (render/display_sink.hpp). Label unit: X11 windows under an Xvfb the
# tests start themselves (they skip saying why without xvfb), and the error paths.
add_executable(carmd_display_tests test_display.cpp)
target_link_libraries(carmd_display_tests PRIVATE carmd_render GTest::gtest_main ${OpenCV_LIBS} PkgConfig::CARMD_X11)
gtest_discover_tests(carmd_display_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit TIMEOUT 120)

# The KMS sink on a real DRM device: the HIL VM's virtio-gpu (tests/vm, label hil-guest);
# outside the VM each test skips saying why.
add_executable(carmd_display_hil_tests test_display.cpp)
target_compile_definitions(carmd_display_hil_tests PRIVATE CARMD_DISPLAY_HIL_TESTS)
target_link_libraries(carmd_display_hil_tests PRIVATE carmd_render GTest::gtest_main ${OpenCV_LIBS} PkgConfig::CARMD_DRM)
gtest_discover_tests(carmd_display_hil_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS hil-guest TIMEOUT 300)

# The registration quality gate on the real GE frames: wrong poses refused on every frame.
add_executable(carmd_registration_gate_tests test_registration_gate.cpp)
target_link_libraries(carmd_registration_gate_tests PRIVATE carmd_daemon carmd_registration carmd_drivers carmd_core
                                                            GTest::gtest_main)
target_compile_definitions(carmd_registration_gate_tests PRIVATE CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
gtest_discover_tests(carmd_registration_gate_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit TIMEOUT 600)

# The appliance: the unit (systemd-analyze verify and security), the .deb CPack
# builds, and its sysusers/tmpfiles files applied to an empty root.
add_test(NAME deploy_package
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/deploy/test_deploy.sh ${CMAKE_BINARY_DIR} ${CMAKE_SOURCE_DIR})
set_tests_properties(deploy_package PROPERTIES LABELS unit SKIP_RETURN_CODE 77 TIMEOUT 600)
# ... and under a real systemd: the .deb installed into the HIL VM booted with systemd
# as init (tests/vm), the unit READY, restarted by its watchdog when hung, stopped cleanly.
add_test(NAME service_vm COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/deploy/test_service_vm.sh ${CMAKE_BINARY_DIR} 1500)
set_tests_properties(service_vm PROPERTIES LABELS hil SKIP_RETURN_CODE 77 TIMEOUT 1800 RUN_SERIAL TRUE)

# The web page in Debian's headless chromium, driven by playwright-core (tests/web,
# installed by scripts/setup.sh); 77 = skipped, saying why. Leaves web-page.png here.
add_test(NAME web_page COMMAND node ${CMAKE_CURRENT_SOURCE_DIR}/web/page.test.mjs $<TARGET_FILE:carmd> ${CMAKE_BINARY_DIR})
set_tests_properties(web_page PROPERTIES LABELS e2e SKIP_RETURN_CODE 77 TIMEOUT 600)

# The fault soak (soak/): its schedule, the simulated devices' faults, the recorder
# through a full disk, the judgement of a recording (unit); and a 2-minute soak of the
# whole daemon under faults (e2e; alone, as it holds both cores at 30 fps). In CI the
# soak judges that each fault recovered before the next one (3 s); the 1 s limit is
# the hour-long run's (docs/trust.md).
add_executable(carmd_soak_tests test_soak.cpp test_overlay_trust.cpp)
target_link_libraries(carmd_soak_tests PRIVATE carmd_soak carmd_daemon GTest::gtest_main)
gtest_discover_tests(carmd_soak_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)
add_test(NAME Soak.TwoMinutesUnderFaults COMMAND carmd soak --minutes 2 --seed 7 --json --max-recovery-ms 3000)
set_tests_properties(Soak.TwoMinutesUnderFaults PROPERTIES LABELS e2e TIMEOUT 600 RUN_SERIAL TRUE)
