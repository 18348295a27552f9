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
  gl_raycaster.cpp
  layer_renderer.cpp
  volume_io.cpp
)
target_include_directories(carmd_render PUBLIC ${OpenCV_INCLUDE_DIRS} PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
target_link_libraries(carmd_render PUBLIC carmd_core Threads::Threads ${OpenCV_LIBS} PRIVATE OpenGL::EGL OpenGL::OpenGL glm::glm ZLIB::ZLIB DCMTK::DCMTK)
if(NOT "display" IN_LIST CARMD_SKIP_AREAS)
  include(${CMAKE_CURRENT_LIST_DIR}/display.cmake OPTIONAL)
endif()
