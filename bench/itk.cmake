# The ITK intensity-based 2D/3D peer (itk_peer.cpp), a benchmark-only build option:
# compiled in only where ITK is installed (scripts/setup-itk.sh, Debian 12's ITK 5.2).
# Without ITK nothing here changes the build. -DCARMD_ITK_PEER=OFF leaves it out
# where ITK is installed, e.g. for the suite's package, which must not depend on ITK.
option(CARMD_ITK_PEER "Build the ITK registration peer into `carmd bench` where ITK is installed" ON)
#
# ITKConfig.cmake loads every installed ITK module, HDF5's among them, and FindHDF5
# test-compiles C: C is enabled only when an ITK config is there to be loaded.
set(_carmd_itk_suffixes)
foreach(_v 5.0 5.1 5.2 5.3 5.4 6.0)
  list(APPEND _carmd_itk_suffixes lib/cmake/ITK-${_v} lib/${CMAKE_LIBRARY_ARCHITECTURE}/cmake/ITK-${_v})
endforeach()
if(CARMD_ITK_PEER)
  find_file(_carmd_itk_config ITKConfig.cmake HINTS ${ITK_DIR} $ENV{ITK_DIR} PATH_SUFFIXES ${_carmd_itk_suffixes}
            NO_CACHE)
endif()
if(_carmd_itk_config)
  enable_language(C)
  find_package(ITK QUIET COMPONENTS ITKCommon ITKRegistrationCommon ITKOptimizers ITKTransform ITKSpatialObjects
                                    ITKImageGrid ITKImageFunction)
endif()
if(ITK_FOUND)
  message(STATUS "carmd: ITK ${ITK_VERSION} found, building the intensity-based registration peer")
  target_sources(carmd_bench PRIVATE ${CMAKE_CURRENT_LIST_DIR}/itk_peer.cpp)
  # SYSTEM: ITK's headers are not clean under carmd's -Wshadow -Wpedantic -Werror.
  target_include_directories(carmd_bench SYSTEM PRIVATE ${ITK_INCLUDE_DIRS})
  target_link_libraries(carmd_bench PRIVATE ${ITK_LIBRARIES})
  target_compile_definitions(carmd_bench PUBLIC CARMD_HAVE_ITK=1)
else()
  message(STATUS "carmd: ITK not found or CARMD_ITK_PEER=OFF, the intensity-based peer is left out (scripts/setup-itk.sh)")
endif()
unset(_carmd_itk_suffixes)
unset(_carmd_itk_config)
