#pragma once
// Reading a vessel centerline model from disk. Format: carmd's centerline JSON, as
// `carmd sim export` writes it (points in LPS mm, radii, segments, optional spots
// of interest). VTK polylines follow with the registration capability.
#include <stdexcept>
#include <string>

#include "core/error.hpp"
#include "core/vessel_model.hpp"

namespace carmd {

// Unreadable or malformed model: the message names the file and the field.
class ModelError : public InputError {
 public:
  explicit ModelError(const std::string& what) : InputError(what, "model") {}
};

VesselModel loadVesselModelJson(const std::string& path);

}  // namespace carmd
