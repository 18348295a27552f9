#pragma once
// The soak's faults: which there are, and a seeded schedule of them (the same seed,
// the same faults, in the same order and lengths). Each fault is a window on the
// monotonic clock; the faults the simulated devices make themselves (the grabber's,
// the HID control's) are read by the run from the same schedule (sim/faults.hpp).
#include <array>
#include <cstdint>
#include <string_view>
#include <vector>

#include "core/time.hpp"
#include "sim/faults.hpp"

namespace carmd::soak {

struct FaultKind {
  std::string_view name;
  double min_s, max_s;  // how long one lasts
};

// Every fault the soak makes. The first four the run's simulated devices act on;
// the soak makes the rest from outside (the C-arm link's datagrams, clients of the
// HTTP and OpenIGTLink servers, the recording's disk).
inline constexpr std::array<FaultKind, 14> kFaultKinds = {{
    {"grabber_unplug", 0.5, 2.0},
    {"grabber_stall", 0.5, 2.0},
    {"corrupt_frames", 0.3, 1.5},
    {"hid_gone", 0.5, 2.0},
    {"angulation_garbage", 0.5, 2.0},      // only noise datagrams, some with the frame's sync bytes
    {"angulation_silence", 0.5, 2.0},      // nothing at all
    {"angulation_out_of_order", 0.5, 1.5},  // old frames again: old sequence numbers and C-arm times
    {"angulation_out_of_range", 0.5, 1.5},  // well-formed samples with impossible geometry
    {"registration_divergence", 1.0, 3.0},  // plausible but wrong angulation: the image disagrees
    {"http_slow_clients", 2.0, 4.0},        // headers a byte at a time; an MJPEG stream never read
    {"http_dead_clients", 2.0, 4.0},        // connections that never send a byte
    {"igtl_slow_clients", 2.0, 4.0},        // clients that never read the streams
    {"igtl_dead_clients", 2.0, 4.0},        // half a header, then nothing
    {"disk_full", 1.0, 3.0},                // the recording's filesystem filled up, then freed
}};

struct ScheduleParams {
  std::uint64_t seed = 1;
  TimeNs start_ns = 0;  // the first fault starts here (after the warm-up)
  TimeNs end_ns = 0;    // ... and the last one ends before here
  double min_gap_s = 3.0, max_gap_s = 5.0;  // quiet time after a fault, to see it recover
  bool disk_full = true;  // false: without (no filesystem of its own to fill)
};

// Faults one after another, none overlapping, each followed by a quiet gap; kinds
// drawn from a shuffled bag so that every kind comes once before any comes again.
std::vector<sim::FaultWindow> makeSchedule(const ScheduleParams& params);

}  // namespace carmd::soak
