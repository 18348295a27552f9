# Tests of the ITK intensity-based peer, only where bench/itk.cmake built it.
if(TARGET carmd_bench)
  get_target_property(_carmd_reg_defs carmd_bench INTERFACE_COMPILE_DEFINITIONS)
  if(_carmd_reg_defs AND "CARMD_HAVE_ITK=1" IN_LIST _carmd_reg_defs)
    add_executable(carmd_itk_tests ${CMAKE_CURRENT_LIST_DIR}/test_itk_peer.cpp)
    target_link_libraries(carmd_itk_tests PRIVATE carmd_bench carmd_sim carmd_core GTest::gtest_main)
    gtest_discover_tests(carmd_itk_tests DISCOVERY_TIMEOUT 60 TEST_LIST carmd_itk_tests_TESTS PROPERTIES TIMEOUT 900)
    # gtest_discover_tests flattens a list-valued property (LABELS "unit;itk" would
    # become LABELS unit plus a bogus property itk), so the labels are set by a script
    # ctest includes after the discovered test list.
    set(_carmd_itk_labels ${CMAKE_CURRENT_BINARY_DIR}/carmd_itk_tests_labels.cmake)
    file(WRITE ${_carmd_itk_labels}
         "foreach(_t IN LISTS carmd_itk_tests_TESTS)\n  set_tests_properties(\"\${_t}\" PROPERTIES LABELS \"unit;itk\")\nendforeach()\n")
    set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${_carmd_itk_labels})
    unset(_carmd_itk_labels)
  endif()
  unset(_carmd_reg_defs)
endif()
