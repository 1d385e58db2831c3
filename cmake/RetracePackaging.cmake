# The Debian package: `cpack -G DEB` in a build folder (the `vehicle` preset is the one to ship)
# makes retrace_VERSION_ARCH.deb with the files of RetraceInstall.cmake, dependencies from the
# binaries (dpkg-shlibdeps, in dpkg-dev), and maintainer scripts that create the `retrace` user and
# /etc/retrace/vehicle.toml (an example) but do not start the service. tools/setup/package-test.sh
# installs it into a clean Debian 12 chroot and runs it.
#
# The architecture is the target's: dpkg --print-architecture natively, from CMAKE_SYSTEM_PROCESSOR
# when cross-compiling (cmake/toolchains/aarch64-linux-gnu.cmake gives arm64), or
# -DRETRACE_DEB_ARCHITECTURE=... .
set(RETRACE_SYSCONF_DIR /etc/retrace)  # the unit's ConfigurationDirectory=retrace

if(NOT RETRACE_DEB_ARCHITECTURE)
  if(CMAKE_CROSSCOMPILING)
    string(TOLOWER "${CMAKE_SYSTEM_PROCESSOR}" processor)
    if(processor MATCHES "^(aarch64|arm64)$")
      set(arch arm64)
    elseif(processor MATCHES "^(x86_64|amd64)$")
      set(arch amd64)
    elseif(processor MATCHES "^arm")
      set(arch armhf)
    else()
      set(arch ${processor})
    endif()
  else()
    find_program(RETRACE_DPKG dpkg)
    if(RETRACE_DPKG)
      execute_process(COMMAND ${RETRACE_DPKG} --print-architecture OUTPUT_VARIABLE arch
        OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
    endif()
    if(NOT arch)
      set(arch amd64)
    endif()
  endif()
  set(RETRACE_DEB_ARCHITECTURE ${arch} CACHE STRING "Debian architecture of the package (amd64, arm64, ...)")
endif()

set(RETRACE_DEB_SCRIPTS ${PROJECT_BINARY_DIR}/install/debian)
foreach(script postinst prerm postrm)
  configure_file(${PROJECT_SOURCE_DIR}/tools/deploy/debian/${script}.in ${RETRACE_DEB_SCRIPTS}/${script} @ONLY
    FILE_PERMISSIONS OWNER_READ OWNER_WRITE OWNER_EXECUTE GROUP_READ GROUP_EXECUTE WORLD_READ WORLD_EXECUTE)
endforeach()

set(CPACK_GENERATOR DEB)
set(CPACK_PACKAGE_NAME retrace)
set(CPACK_PACKAGE_VERSION ${PROJECT_VERSION})
set(CPACK_PACKAGE_VENDOR "Retrace")
set(CPACK_PACKAGE_CONTACT "Retrace maintainers <retrace@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "Bi-directional visual loop closure for forestry machines")
set(CPACK_PACKAGE_DESCRIPTION "The retrace program and its systemd service: live loop closure on the
vehicle's cameras and CAN odometry (retrace run), recording (retrace record) and
replay of recordings (retrace replay), with the shipped place and pose models.")
# The package has exactly the configured layout (the configs and the unit name CMAKE_INSTALL_PREFIX).
set(CPACK_PACKAGING_INSTALL_PREFIX ${CMAKE_INSTALL_PREFIX})
set(CPACK_STRIP_FILES ON)
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)  # retrace_0.1.0_amd64.deb
set(CPACK_DEBIAN_PACKAGE_ARCHITECTURE ${RETRACE_DEB_ARCHITECTURE})
set(CPACK_DEBIAN_PACKAGE_SECTION science)
set(CPACK_DEBIAN_PACKAGE_PRIORITY optional)
# The shared libraries' packages: dpkg-shlibdeps finds them from the binary, in the dpkg database of
# the machine that packages. A cross build's target libraries are not in it (the sysroot has no dpkg
# database, and several arm64 library packages cannot be installed beside their amd64 twins), so
# there the list comes from outside: RETRACE_DEB_DEPENDS, which tools/setup/package-test.sh takes
# from a native build of the same sources (docs/deployment.md, "The arm64 package").
set(RETRACE_DEB_DEPENDS "" CACHE STRING "Depends of the package's shared libraries (empty: dpkg-shlibdeps)")
if(RETRACE_DEB_DEPENDS)
  set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS OFF)
  set(CPACK_DEBIAN_PACKAGE_DEPENDS "${RETRACE_DEB_DEPENDS}")
else()
  set(CPACK_DEBIAN_PACKAGE_SHLIBDEPS ON)
  set(CPACK_DEBIAN_PACKAGE_DEPENDS "passwd")  # useradd (postinst); dpkg-shlibdeps adds the libraries
endif()
# The plots of `retrace bench pipeline` and the eval tools (tools build).
set(CPACK_DEBIAN_PACKAGE_SUGGESTS "python3-matplotlib")
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA ${RETRACE_DEB_SCRIPTS}/postinst ${RETRACE_DEB_SCRIPTS}/prerm
  ${RETRACE_DEB_SCRIPTS}/postrm)
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
include(CPack)
