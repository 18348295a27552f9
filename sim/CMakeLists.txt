add_library(carmd_sim
  phantom.cpp
  fluoro.cpp
  sources.cpp
  scenario.cpp
  registration_cases.cpp
  faults.cpp
  catheter.cpp
)
target_link_libraries(carmd_sim PUBLIC carmd_core PRIVATE nlohmann_json::nlohmann_json)

