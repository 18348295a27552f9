#include "render/gl_shader.hpp"

#define GL_GLEXT_PROTOTYPES
#include <GL/glcorearb.h>

namespace carmd::gl_detail {
namespace {

// The whole info log, however long the driver makes it.
// glGetProgramiv / glGetProgramInfoLog have the shader calls' signatures.
std::string infoLog(GLuint object, PFNGLGETSHADERIVPROC get_iv, PFNGLGETSHADERINFOLOGPROC get_log) {
  GLint length = 0;
  get_iv(object, GL_INFO_LOG_LENGTH, &length);
  std::string log(static_cast<std::size_t>(length > 0 ? length : 1), '\0');
  GLsizei written = 0;
  get_log(object, static_cast<GLsizei>(log.size()), &written, log.data());
  log.resize(static_cast<std::size_t>(written > 0 ? written : 0));
  return log;
}

// The compiled shader, or 0 with `why` set.
GLuint compile(GLenum type, const char* source, const char* name, std::string& why) {
  const GLuint shader = glCreateShader(type);
  glShaderSource(shader, 1, &source, nullptr);
  glCompileShader(shader);
  GLint ok = 0;
  glGetShaderiv(shader, GL_COMPILE_STATUS, &ok);
  if (ok) return shader;
  why = std::string(name) + (type == GL_VERTEX_SHADER ? " vertex" : " fragment") +
        " shader does not compile: " + infoLog(shader, glGetShaderiv, glGetShaderInfoLog);
  glDeleteShader(shader);
  return 0;
}

}  // namespace

unsigned linkProgram(const char* vertex_source, const char* fragment_source, const char* name, std::string& why) {
  const GLuint vs = compile(GL_VERTEX_SHADER, vertex_source, name, why);
  if (!vs) return 0;
  const GLuint fs = compile(GL_FRAGMENT_SHADER, fragment_source, name, why);
  if (!fs) {
    glDeleteShader(vs);
    return 0;
  }
  const GLuint program = glCreateProgram();
  glAttachShader(program, vs);
  glAttachShader(program, fs);
  glLinkProgram(program);
  glDeleteShader(vs);  // flagged only: freed with the program
  glDeleteShader(fs);
  GLint ok = 0;
  glGetProgramiv(program, GL_LINK_STATUS, &ok);
  if (ok) return program;
  why = std::string(name) + " program does not link: " + infoLog(program, glGetProgramiv, glGetProgramInfoLog);
  glDeleteProgram(program);
  return 0;
}

}  // namespace carmd::gl_detail
