# libFuzzer targets: one executable fuzz_<name> per parser of outside input
# (docs/fuzzing.md). Clang only. The whole build must be instrumented for coverage,
# so configure it with
#   -DCMAKE_CXX_FLAGS=-fsanitize=fuzzer-no-link,address,undefined
# (scripts/fuzz.sh does, with -fno-sanitize-recover=undefined); each target here
# links libFuzzer's main with -fsanitize=fuzzer.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "CARMD_FUZZ needs clang (e.g. CXX=clang++-14); this is ${CMAKE_CXX_COMPILER_ID}")
endif()
if(NOT CMAKE_CXX_FLAGS MATCHES "fuzzer-no-link")
  message(WARNING "CARMD_FUZZ: CMAKE_CXX_FLAGS lacks -fsanitize=fuzzer-no-link: the libraries will not be "
                  "coverage-instrumented (use scripts/fuzz.sh)")
endif()

# The parsers, compiled again here by themselves: linking the whole carmd_drivers /
# carmd_registration / carmd_daemon would build the renderer, the pipeline and the
# Ceres-heavy registration with the sanitizers first (tens of minutes on two cores).
# The sources are the libraries' own, so what is fuzzed is what ships.
set(_d ${PROJECT_SOURCE_DIR}/drivers)
add_library(carmd_fuzz_drivers STATIC
  ${_d}/angulation_protocol.cpp ${_d}/angulation_auth.cpp
  ${_d}/hid_descriptor.cpp ${_d}/hid_mapping.cpp ${_d}/hid_recording.cpp ${_d}/hid_describe.cpp ${_d}/hid_source.cpp
  ${_d}/dicom_pixels.cpp ${_d}/xa_run.cpp
  ${_d}/volume_io.cpp ${_d}/volume_common.cpp ${_d}/volume_metaimage.cpp ${_d}/volume_nrrd.cpp
  ${_d}/volume_nifti.cpp ${_d}/volume_dicom_series.cpp
  ${_d}/pacs_net.cpp ${_d}/angulation_track.cpp)
target_link_libraries(carmd_fuzz_drivers PUBLIC carmd_core nlohmann_json::nlohmann_json spdlog::spdlog DCMTK::DCMTK
                      PRIVATE PkgConfig::HIDAPI PkgConfig::LIBUSB ${OpenCV_LIBS} ZLIB::ZLIB
                              ${CARMD_NIFTI2_LIBRARY} ${CARMD_ZNZ_LIBRARY} OpenSSL::Crypto)
target_include_directories(carmd_fuzz_drivers SYSTEM PRIVATE ${CARMD_NIFTI_INCLUDE_DIR})

set(_r ${PROJECT_SOURCE_DIR}/registration)
add_library(carmd_fuzz_registration STATIC
  ${_r}/vessel_model_io.cpp ${_r}/vtk_centerlines.cpp ${_r}/vtk_legacy_reader.cpp ${_r}/vtk_xml_reader.cpp)
target_link_libraries(carmd_fuzz_registration PUBLIC carmd_core
                      PRIVATE nlohmann_json::nlohmann_json ZLIB::ZLIB EXPAT::EXPAT)

set(_m ${PROJECT_SOURCE_DIR}/daemon)
add_library(carmd_fuzz_daemon STATIC
  ${_m}/config.cpp ${_m}/igtl_reader.cpp ${_m}/igtl_messages.cpp ${_m}/raw_format.cpp)
target_link_libraries(carmd_fuzz_daemon PUBLIC carmd_core spdlog::spdlog tomlplusplus::tomlplusplus
                      nlohmann_json::nlohmann_json OpenIGTLink ${OpenCV_LIBS} OpenSSL::Crypto)
target_include_directories(carmd_fuzz_daemon SYSTEM PUBLIC ${OpenIGTLink_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
target_link_directories(carmd_fuzz_daemon PUBLIC ${OpenIGTLink_LIBRARY_DIRS})

# The control API's request bodies (daemon/control_requests.cpp) over LiveControl.
add_library(carmd_fuzz_http STATIC ${_m}/control_requests.cpp ${_m}/live_control.cpp)
target_link_libraries(carmd_fuzz_http PUBLIC carmd_fuzz_daemon)

add_library(carmd_fuzz_support STATIC fuzz_support.cpp)
target_link_libraries(carmd_fuzz_support PUBLIC carmd_core spdlog::spdlog PRIVATE DCMTK::DCMTK)

# name: sources after it, then LIBS ...
set(CARMD_FUZZ_TARGETS "")
function(carmd_fuzz name)
  cmake_parse_arguments(F "" "" "LIBS" ${ARGN})
  add_executable(fuzz_${name} fuzz_${name}.cpp)
  target_link_libraries(fuzz_${name} PRIVATE carmd_fuzz_support ${F_LIBS})
  target_compile_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
  set_property(GLOBAL APPEND PROPERTY CARMD_FUZZ_TARGETS fuzz_${name})
endfunction()

carmd_fuzz(angulation_serial LIBS carmd_fuzz_drivers)
carmd_fuzz(angulation_udp LIBS carmd_fuzz_drivers)
carmd_fuzz(hid_descriptor LIBS carmd_fuzz_drivers)
carmd_fuzz(hid_recording LIBS carmd_fuzz_drivers)
carmd_fuzz(config LIBS carmd_fuzz_daemon)
carmd_fuzz(xa_run LIBS carmd_fuzz_drivers)
carmd_fuzz(volume_metaimage LIBS carmd_fuzz_drivers)
carmd_fuzz(volume_nrrd LIBS carmd_fuzz_drivers)
carmd_fuzz(volume_nifti LIBS carmd_fuzz_drivers)
carmd_fuzz(volume_dicom LIBS carmd_fuzz_drivers)
carmd_fuzz(vtk_legacy LIBS carmd_fuzz_registration)
carmd_fuzz(vtk_xml LIBS carmd_fuzz_registration)
carmd_fuzz(igtl LIBS carmd_fuzz_daemon)
carmd_fuzz(http_settings LIBS carmd_fuzz_http)
carmd_fuzz(http_mirror LIBS carmd_fuzz_http)
carmd_fuzz(pacs_received LIBS carmd_fuzz_drivers)
carmd_fuzz(angulation_track LIBS carmd_fuzz_drivers)
carmd_fuzz(raw_recording LIBS carmd_fuzz_daemon)

get_property(_targets GLOBAL PROPERTY CARMD_FUZZ_TARGETS)
add_custom_target(fuzz_all DEPENDS ${_targets})
