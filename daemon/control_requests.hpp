#pragma once
// The control API's request bodies (POST /api/settings, POST /api/mirror), parsed
// and applied to LiveControl as the HTTP routes do (daemon/http_server.cpp), apart
// from the server so that tests and fuzz/ reach them without one.
#include <string>

#include <nlohmann/json.hpp>

namespace carmd {

class LiveControl;

// What a POST handler answers: the HTTP status and the JSON body (as text).
struct HttpReply {
  int status = 200;
  std::string body;
};
// POST /api/settings, {"key": value, ...}: 200 {"applied": ...} or 400 {"error", "field"};
// POST /api/mirror, {"action": ..., amounts}: 202 {"queued": ...} or 400 {"error", "field"}.
HttpReply postSettings(LiveControl& control, const std::string& body);
HttpReply postMirror(LiveControl& control, const std::string& body);

// A TOML value text (as the configuration table prints it) as JSON: strings,
// numbers, booleans and arrays of them are JSON too; anything else stays text.
nlohmann::json jsonValue(const std::string& toml);

}  // namespace carmd
