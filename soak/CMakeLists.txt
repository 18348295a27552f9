# `carmd soak`: the fault soak (a supervisor of `carmd run`, like the benchmarks kept
# out of the product libraries; only the carmd binary and the soak's tests link it).
add_library(carmd_soak
  schedule.cpp
  analysis.cpp
  clients.cpp
  soak.cpp
)
target_link_libraries(carmd_soak PUBLIC carmd_sim nlohmann_json::nlohmann_json
                                 PRIVATE carmd_daemon carmd_drivers carmd_core spdlog::spdlog)
