#pragma once
// Compiling GLSL and linking a program: the one place the ray caster and the display
// sinks turn shader source into a GL program. The context must be current.
#include <string>

#include "render/egl_context.hpp"  // RenderError

namespace carmd {
namespace gl_detail {
// The linked program, or 0 with `why` set to the error naming `name`, the stage that
// failed and the driver's log; nothing is left allocated on failure.
unsigned linkProgram(const char* vertex_source, const char* fragment_source, const char* name, std::string& why);
}  // namespace gl_detail

// Compiles a vertex + fragment shader pair and links them. Throws `Error` (RenderError,
// or a subclass such as DisplayError) with the driver's compile or link log.
template <class Error = RenderError>
unsigned linkGlProgram(const char* vertex_source, const char* fragment_source, const char* name) {
  std::string why;
  const unsigned program = gl_detail::linkProgram(vertex_source, fragment_source, name, why);
  if (program == 0) throw Error(why);
  return program;
}

}  // namespace carmd
