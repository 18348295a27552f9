cmake_minimum_required(VERSION 3.25)
project(carmd VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()

option(CARMD_WERROR "Treat warnings as errors (on in CI)" OFF)
option(BUILD_TESTING "Build the tests (tests/)" ON)
add_compile_options(-Wall -Wextra -Wpedantic -Wshadow -Wnon-virtual-dtor)
if(CARMD_WERROR)
  add_compile_options(-Werror)
endif()

# Sanitizers for the whole build (tests included): "address,undefined" or "thread".
set(CARMD_SANITIZE "" CACHE STRING "sanitizers for every target: address,undefined | thread | empty")
# libFuzzer targets (fuzz/, built with clang only): every parser of outside input.
option(CARMD_FUZZ "Build the libFuzzer targets in fuzz/ (clang)" OFF)
include(${CMAKE_CURRENT_LIST_DIR}/cmake/sanitize.cmake)

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
include(GNUInstallDirs)  # bin, etc, share/doc/carmd

find_package(Threads REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d)
find_package(Ceres REQUIRED)
find_package(glm REQUIRED)
find_package(OpenGL REQUIRED COMPONENTS EGL OpenGL)
find_package(spdlog REQUIRED)
find_package(CLI11 REQUIRED)
find_package(tomlplusplus REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(ZLIB REQUIRED)
find_package(OpenSSL 3 REQUIRED)  # libcrypto: HMAC-SHA256 of authenticated angulation frames
find_package(EXPAT REQUIRED)
find_package(DCMTK REQUIRED)
find_package(OpenIGTLink REQUIRED NO_MODULE)  # Debian's libopenigtlink-dev 1.11 (old-style config)
find_package(PkgConfig REQUIRED)
pkg_check_modules(HIDAPI REQUIRED IMPORTED_TARGET hidapi-hidraw)
pkg_check_modules(LIBUSB REQUIRED IMPORTED_TARGET libusb-1.0)
pkg_check_modules(SYSTEMD REQUIRED IMPORTED_TARGET libsystemd)  # sd_notify, the journal
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)  # the status API and web page
# Video files (grabber captures, screen recordings) and lossless FFV1 recordings
pkg_check_modules(FFMPEG REQUIRED IMPORTED_TARGET libavformat libavcodec libavutil libswscale)

# Where the shared real data lives (tests read it, never copy it).
set(CARMD_SHARED_DATA "${CMAKE_SOURCE_DIR}/../shared/data" CACHE PATH "shared real data")

add_subdirectory(core)
add_subdirectory(sim)
add_subdirectory(drivers)
add_subdirectory(registration)
add_subdirectory(render)
add_subdirectory(daemon)
add_subdirectory(bench)
add_subdirectory(soak)
add_subdirectory(deploy)
if(CARMD_FUZZ)
  add_subdirectory(fuzz)
endif()

if(BUILD_TESTING)
  find_package(GTest REQUIRED)
  enable_testing()
  add_subdirectory(tests)
endif()

install(DIRECTORY docs/ DESTINATION ${CMAKE_INSTALL_DOCDIR})
install(FILES README.md DESTINATION ${CMAKE_INSTALL_DOCDIR})
