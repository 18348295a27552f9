add_library(carmd_sim
  phantom.cpp
  fluoro.cpp
  sources.cpp
  scenario.cpp
)
target_link_libraries(carmd_sim PUBLIC carmd_core)

# Registration benchmark cases (folded in once done).
if(NOT "regbench" IN_LIST CARMD_SKIP_AREAS)
  include(${CMAKE_CURRENT_LIST_DIR}/regbench.cmake OPTIONAL)
endif()
