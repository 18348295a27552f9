add_library(carmd_daemon
  config.cpp
  compositor.cpp
  recorder.cpp
  pipeline.cpp
  commands.cpp
  register.cpp
  bench_register.cpp
)
target_link_libraries(carmd_daemon
  PUBLIC carmd_core carmd_sim carmd_render carmd_registration carmd_drivers
         spdlog::spdlog tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json ${OpenCV_LIBS})

add_executable(carmd main.cpp)
target_link_libraries(carmd PRIVATE carmd_daemon CLI11::CLI11)

