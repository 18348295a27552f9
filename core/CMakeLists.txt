add_library(carmd_core
  geometry.cpp
  mirror.cpp
  mirror_controller.cpp
  time.cpp
  pacer.cpp
  device_status.cpp
  progress.cpp
  secret_file.cpp
)
target_include_directories(carmd_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(carmd_core PUBLIC Eigen3::Eigen Threads::Threads)
