include(GoogleTest)

# Unit and property tests of the libraries.
add_executable(carmd_unit_tests
  test_geometry.cpp
  test_mirror.cpp
  test_pipeline_parts.cpp
  test_depth_encoding.cpp
  test_phantom.cpp
  test_fluoro.cpp
  test_sim_sources.cpp
  test_volume_io.cpp
  test_compositing.cpp
  test_xa_run.cpp
  test_vtk_centerlines.cpp
  test_refine.cpp
)
target_link_libraries(carmd_unit_tests PRIVATE carmd_core carmd_sim carmd_render carmd_drivers carmd_registration GTest::gtest_main ${OpenCV_LIBS}
                                               ZLIB::ZLIB DCMTK::DCMTK)
target_compile_definitions(carmd_unit_tests PRIVATE CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
gtest_discover_tests(carmd_unit_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS unit)

# The renderer on this machine's EGL/OpenGL (Mesa llvmpipe without a GPU).
add_executable(carmd_render_tests test_render.cpp)
target_link_libraries(carmd_render_tests PRIVATE carmd_core carmd_sim carmd_render GTest::gtest_main)
gtest_discover_tests(carmd_render_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS render TIMEOUT 300)

# End-to-end tests drive the real binary.
add_executable(carmd_e2e_tests test_cli.cpp test_e2e.cpp)
target_link_libraries(carmd_e2e_tests PRIVATE carmd_core carmd_sim nlohmann_json::nlohmann_json GTest::gtest_main
                                              ${OpenCV_LIBS})
target_compile_definitions(carmd_e2e_tests PRIVATE CARMD_BIN="$<TARGET_FILE:carmd>" CARMD_SHARED_DATA="${CARMD_SHARED_DATA}")
add_dependencies(carmd_e2e_tests carmd)
gtest_discover_tests(carmd_e2e_tests DISCOVERY_TIMEOUT 60 PROPERTIES LABELS e2e TIMEOUT 600)

# Driver test areas under construction (folded in here once done).
foreach(area hid angulation v4l2 regbench itk)
  if(NOT area IN_LIST CARMD_SKIP_AREAS)
    include(${CMAKE_CURRENT_LIST_DIR}/${area}.cmake OPTIONAL)
  endif()
endforeach()
