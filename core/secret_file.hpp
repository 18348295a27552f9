#pragma once
// Reading a secret (a token, a key) from a file that only carmd's user may read:
// a regular file, not a symlink, owned by the effective user, no group or other
// permission bits. What the HTTP control token and the angulation HMAC key share.
#include <cstddef>
#include <string>

namespace carmd {

// The file's contents (at most max_bytes). Throws std::runtime_error whose text
// starts with `what` (e.g. "input.udp.key_file /etc/carmd/carm.key") and says
// what is wrong: missing, not a regular file, another owner, readable by others.
std::string readPrivateFile(const std::string& path, const std::string& what, std::size_t max_bytes = 4096);

}  // namespace carmd
