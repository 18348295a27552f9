# The GLSL sources, compiled in as strings.
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/shaders/fullscreen.vert FULLSCREEN_VERT)
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/shaders/raycast.frag RAYCAST_FRAG)
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/shaders/mirror.vert MIRROR_VERT)
file(READ ${CMAKE_CURRENT_SOURCE_DIR}/shaders/mirror.frag MIRROR_FRAG)
configure_file(shaders.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/generated/render/shaders.hpp @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
  shaders/fullscreen.vert shaders/raycast.frag shaders/mirror.vert shaders/mirror.frag)

add_library(carmd_render
  depth_encoding.cpp
  cpu_overlay.cpp
  compositing.cpp
  raycast_scene.cpp
  cpu_raycaster.cpp
  egl_context.cpp
  gl_shader.cpp
  gl_raycaster.cpp
  layer_renderer.cpp
)
target_include_directories(carmd_render PUBLIC ${OpenCV_INCLUDE_DIRS} PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
target_link_libraries(carmd_render PUBLIC carmd_core Threads::Threads ${OpenCV_LIBS} PRIVATE OpenGL::EGL OpenGL::OpenGL glm::glm)
# The display sinks (render/display_sink.hpp): an X11 window and DRM/KMS + GBM, both
# through EGL + OpenGL. Debian: libx11-dev libgbm-dev libdrm-dev (xvfb for the tests).
# GLOBAL: the display tests link them too (X11 to read the window back, libdrm the scanout).
pkg_check_modules(CARMD_X11 REQUIRED IMPORTED_TARGET GLOBAL x11)
pkg_check_modules(CARMD_GBM REQUIRED IMPORTED_TARGET GLOBAL gbm)
pkg_check_modules(CARMD_DRM REQUIRED IMPORTED_TARGET GLOBAL libdrm)
target_sources(carmd_render PRIVATE
  display_sink.cpp
  display_x11.cpp
  display_kms.cpp)
target_link_libraries(carmd_render PRIVATE PkgConfig::CARMD_X11 PkgConfig::CARMD_GBM PkgConfig::CARMD_DRM)
