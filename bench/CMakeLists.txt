# Benchmarks and their peers: the `carmd bench` subcommands (frame-path, render,
# register, instrument) and the ITK intensity-based registration peer. Kept out of the product
# libraries; only the carmd binary and the benchmark's tests link it.
add_library(carmd_bench
  timing.cpp
  bench_frame_path.cpp
  bench_render.cpp
  bench_register.cpp
  bench_instrument.cpp
)
target_link_libraries(carmd_bench PUBLIC carmd_daemon nlohmann_json::nlohmann_json
                                  PRIVATE carmd_core carmd_sim carmd_render carmd_registration spdlog::spdlog
                                          ${OpenCV_LIBS})

# The ITK intensity-based peer, built only where ITK is installed.
include(${CMAKE_CURRENT_LIST_DIR}/itk.cmake)
