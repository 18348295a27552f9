#pragma once
// The web page's files, built into the binary (daemon/web/, embedded by
// daemon/web/embed.cmake): the page works with no network and no CDN.
#include <string_view>
#include <utility>

namespace carmd {

struct WebAsset {
  std::string_view content_type;
  std::string_view body;
};

// "/index.html", "/app.js", "/style.css"; nullptr for any other path.
const WebAsset* webAsset(std::string_view path);

}  // namespace carmd
