add_library(carmd_registration
  registration.cpp
  vessel_model_io.cpp
  vtk_centerlines.cpp
  vtk_legacy_reader.cpp
  vtk_xml_reader.cpp
  vessel_features.cpp
  refine.cpp
  global_search.cpp
  tracker.cpp
  instrument.cpp
)
target_link_libraries(carmd_registration PUBLIC carmd_core PRIVATE Ceres::ceres nlohmann_json::nlohmann_json ${OpenCV_LIBS}
                                         ZLIB::ZLIB EXPAT::EXPAT)
target_include_directories(carmd_registration PRIVATE ${OpenCV_INCLUDE_DIRS})
