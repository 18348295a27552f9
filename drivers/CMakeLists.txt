add_library(carmd_drivers
  device_inventory.cpp
  xa_run.cpp
)
target_link_libraries(carmd_drivers PUBLIC carmd_core PRIVATE PkgConfig::HIDAPI PkgConfig::LIBUSB DCMTK::DCMTK)

# Driver areas under construction each keep their sources in one fragment (folded in here once done).
foreach(area hid angulation v4l2)
  if(NOT area IN_LIST CARMD_SKIP_AREAS)
    include(${CMAKE_CURRENT_LIST_DIR}/${area}.cmake OPTIONAL)
  endif()
endforeach()
