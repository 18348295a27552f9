#pragma once
// A recorded C-arm angulation track for a video file: JSON lines, one sample per line,
//   {"t_s": 0.0, "primary_deg": -30.1, "secondary_deg": 0.2, "sid_mm": 1195, "sod_mm": 785,
//    "table_mm": [0, 12.5, 0], "moving": false}
// t_s: seconds from the video's first frame (increasing; may be negative: valid from
// before the first frame); table_mm (patient LPS, default 0,0,0) and moving (default
// false) are optional. The names and ranges are Angulation's own (core/geometry.hpp).
// Each frame uses the newest sample at or before its time, as from the live C-arm, so
// a frame more than [carm] stale_after_ms after its sample is not live.
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/geometry.hpp"
#include "core/time.hpp"

namespace carmd::drivers {

// The message names the file, the line and the key.
class AngulationTrackError : public InputError {
 public:
  explicit AngulationTrackError(const std::string& what) : InputError(what, "angulation track") {}
};

struct TrackSample {
  TimeNs t_ns = 0;  // from the video's first frame
  Angulation angulation;
};

std::vector<TrackSample> readAngulationTrack(const std::string& path);
// One line per sample, in the format above (table_mm and moving always written).
void writeAngulationTrack(const std::string& path, const std::vector<TrackSample>& samples);

}  // namespace carmd::drivers
