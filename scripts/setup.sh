#!/usr/bin/env bash
# Installs every Debian 12 package carmd's build, tests and benchmarks need.
# Non-interactive and idempotent: packages already present are left alone.
# `setup.sh --only PKG...` installs just those the same way (scripts/setup-itk.sh).
set -euo pipefail

packages=(
  build-essential cmake ninja-build pkg-config git
  # devices
  libusb-1.0-0-dev libhidapi-dev linux-libc-dev
  # vision, registration, geometry
  libopencv-dev libceres-dev libglm-dev libeigen3-dev
  # rendering: EGL + GL through glvnd, Mesa llvmpipe for machines without a GPU
  libegl-dev libgl-dev libopengl-dev libgles-dev libegl-mesa0 libgl1-mesa-dri
  # display sinks: an X11 window (Xvfb in the tests) and DRM/KMS + GBM fullscreen
  libx11-dev libgbm-dev libdrm-dev xvfb
  # daemon plumbing; libsystemd for sd_notify and the journal
  libspdlog-dev libcli11-dev libtomlplusplus-dev nlohmann-json3-dev libsystemd-dev
  libcpp-httplib-dev  # the status and control API, metrics and web page (HTTP, HTTPS)
  libssl-dev  # OpenSSL: HTTPS, and HMAC-SHA256 of authenticated angulation frames
  # OpenIGTLink to navigation workstations: the reference library, and its example
  # programs (as source) that the tests build and run as the other side
  libopenigtlink-dev openigtlink-examples
  # the service and its package: systemd-analyze checks the unit, cpack's
  # dpkg-shlibdeps (dpkg-dev) finds the package's dependencies and needs `file`
  systemd dpkg-dev file
  # DICOM; zlib for MetaImage/NRRD/NIfTI compressed volumes
  libdcmtk-dev zlib1g-dev
  # video files: FFmpeg's libraries read captures and write lossless FFV1 recordings
  libavformat-dev libavcodec-dev libavutil-dev libswscale-dev
  # the PACS tests: a real PACS (Orthanc, started by the test on loopback) and DCMTK's
  # command-line tools (storescu feeds carmd's C-STORE listener)
  orthanc dcmtk
  libnifti2-dev  # NIfTI-1/NIfTI-2 volumes (drivers/volume_nifti.cpp); pulls libniftiio-dev's headers
  # VTK .vtp centerlines: expat is the XML tokenizer
  libexpat1-dev
  # tests and benchmarks; the web page's test drives Debian's chromium (never a
  # downloaded browser) and openssl makes the HTTPS test's certificate
  libgtest-dev libgmock-dev chromium openssl
  # the fuzz targets (fuzz/, scripts/fuzz.sh): clang with libFuzzer; llvm for the
  # symbolizer that names the frames of a sanitizer report
  clang-14 libfuzzer-14-dev llvm-14
  # hardware-in-the-loop VM (tests/vm/): qemu boots Debian's own kernel (fetched
  # with apt-get download, unpacked with dpkg -x, never installed here) from a
  # busybox initramfs; kmod's depmod/modprobe resolve its modules; cpio packs it;
  # xz/zstd unpack compressed modules; libelf1 runs kbuild's objtool for v4l2loopback
  qemu-system-x86 busybox-static kmod cpio xz-utils zstd libelf1
  # the appliance's VM test boots this root with systemd as init: udev gives the
  # device nodes their groups there (and runs carmd's rules), as in the suite
  udev
)

only=false
if [ "${1:-}" = "--only" ]; then
  shift
  packages=("$@")
  only=true
fi
# Node.js and npm for the web page's test (tests/web): the machine's, else Debian's.
$only || command -v npm >/dev/null || packages+=(nodejs npm)

# The web page's test driver, playwright-core, from the npm registry as locked.
npm_modules() {
  $only && return 0
  (cd "$(dirname "$0")/../tests/web" && npm ci --no-audit --no-fund --loglevel=error)
}

missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "setup: all ${#packages[@]} packages present"
  npm_modules
  exit 0
fi

SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
echo "setup: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
# Recommends pull in documentation and GUI bits nothing here needs.
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
npm_modules
