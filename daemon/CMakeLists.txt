add_library(carmd_daemon
  config.cpp
  compositor.cpp
  frame_record.cpp
  recorder.cpp
  line_file.cpp
  # the black-box recording of every input (raw_format.hpp) and its replay
  raw_format.cpp
  raw_recorder.cpp
  raw_replay.cpp
  pipeline.cpp
  pipeline_builder.cpp
  run_modes.cpp
  commands.cpp
  register.cpp
  service_notifier.cpp
  journal.cpp
  live_status.cpp
  live_control.cpp
  preview.cpp
  status_api.cpp
  http_server.cpp
  control_requests.cpp  # the control API's request bodies
  # OpenIGTLink (Debian's libopenigtlink 1.11 packs and unpacks the messages)
  igtl_messages.cpp
  igtl_reader.cpp
  igtl_feed.cpp
  igtl_server.cpp
  progress_printer.cpp
  # carmd pacs: DICOM networking with the PACS (drivers/pacs_*), the send queue in a run
  pacs_command.cpp
  ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp
)
# The web page, built into the binary.
set(CARMD_WEB_FILES index.html app.js style.css)
list(TRANSFORM CARMD_WEB_FILES PREPEND ${CMAKE_CURRENT_SOURCE_DIR}/web/ OUTPUT_VARIABLE CARMD_WEB_PATHS)
add_custom_command(
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp
  COMMAND ${CMAKE_COMMAND} "-DFILES=${CARMD_WEB_FILES}" -DDIR=${CMAKE_CURRENT_SOURCE_DIR}/web
          -DOUT=${CMAKE_CURRENT_BINARY_DIR}/web_assets.cpp -P ${CMAKE_CURRENT_SOURCE_DIR}/web/embed.cmake
  DEPENDS ${CARMD_WEB_PATHS} ${CMAKE_CURRENT_SOURCE_DIR}/web/embed.cmake
  COMMENT "Embedding the web page"
  VERBATIM)
target_link_libraries(carmd_daemon
  PUBLIC carmd_core carmd_sim carmd_render carmd_registration carmd_drivers
         spdlog::spdlog tomlplusplus::tomlplusplus nlohmann_json::nlohmann_json ${OpenCV_LIBS}
  PRIVATE PkgConfig::SYSTEMD PkgConfig::HTTPLIB CLI11::CLI11 OpenIGTLink)
# OpenIGTLink 1.11's CMake is old-style: its headers and library directory by hand.
target_include_directories(carmd_daemon SYSTEM PRIVATE ${OpenIGTLink_INCLUDE_DIRS})
target_link_directories(carmd_daemon PUBLIC ${OpenIGTLink_LIBRARY_DIRS})
target_compile_definitions(carmd_daemon PRIVATE CARMD_VERSION="${PROJECT_VERSION}")

# The binary also carries the `carmd bench` subcommands (bench/, built after daemon/)
# and `carmd soak` (soak/).
add_executable(carmd main.cpp)
target_link_libraries(carmd PRIVATE carmd_daemon carmd_bench carmd_soak CLI11::CLI11)

install(TARGETS carmd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# The embedded default, as a file to start a site's --config from.
install(FILES default_config.toml DESTINATION /etc/carmd RENAME carmd.toml)  # a conffile in the package

