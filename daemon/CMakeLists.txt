add_library(carmd_daemon
  config.cpp
  compositor.cpp
  frame_record.cpp
  recorder.cpp
  pipeline.cpp
  pipeline_builder.cpp
  run_modes.cpp
  commands.cpp
  register.cpp
  service_notifier.cpp
  journal.cpp
)
target_link_libraries(carmd_daemon
  PUBLIC carmd_core carmd_sim carmd_render carmd_registration carmd_drivers
         spdlog::spdlog tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json ${OpenCV_LIBS}
  PRIVATE PkgConfig::SYSTEMD)

# The binary also carries the `carmd bench` subcommands (bench/, built after daemon/).
add_executable(carmd main.cpp)
target_link_libraries(carmd PRIVATE carmd_daemon carmd_bench CLI11::CLI11)

install(TARGETS carmd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# The embedded default, as a file to start a site's --config from.
install(FILES default_config.toml DESTINATION /etc/carmd RENAME carmd.toml)  # a conffile in the package

