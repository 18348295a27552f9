# The suite appliance: the systemd unit, its user, state directory and udev
# rules, installed with the binary (daemon/) and packaged as a .deb by CPack:
#   cmake --build build --target package  ->  build/carmd_<version>_amd64.deb
# Paths are the Debian ones whatever CMAKE_INSTALL_PREFIX is (systemd looks there).
set(CARMD_UNIT_DIR /usr/lib/systemd/system CACHE PATH "systemd system units")
install(FILES carmd.service DESTINATION ${CARMD_UNIT_DIR})
install(FILES carmd.sysusers DESTINATION /usr/lib/sysusers.d RENAME carmd.conf)
install(FILES carmd.tmpfiles DESTINATION /usr/lib/tmpfiles.d RENAME carmd.conf)
install(FILES 60-carmd.rules DESTINATION /usr/lib/udev/rules.d)

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME carmd)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_CONTACT "carmd engineers <carmd@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "live X-ray angiography overlay with the virtual mirror (Wang et al., ISMAR 2012)")
set(CPACK_PACKAGING_INSTALL_PREFIX /usr)
set(CPACK_STRIP_FILES ON)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)  # carmd_<version>_amd64.deb
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)   # Depends: from the shared libraries it links
set(CPACK_DEBIAN_PACKAGE_DEPENDS "systemd")  # sysusers, tmpfiles, the unit
set(CPACK_DEBIAN_PACKAGE_RECOMMENDS "libegl-mesa0, libgl1-mesa-dri")  # EGL on llvmpipe without a GPU
set(CPACK_DEBIAN_COMPRESSION_TYPE gzip)
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
    ${CMAKE_CURRENT_SOURCE_DIR}/conffiles ${CMAKE_CURRENT_SOURCE_DIR}/postinst
    ${CMAKE_CURRENT_SOURCE_DIR}/prerm ${CMAKE_CURRENT_SOURCE_DIR}/postrm)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
include(CPack)
