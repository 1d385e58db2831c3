# Cross build for 64-bit ARM Linux (Jetson-class, i.MX 8-class) with Debian's cross toolchain
# (crossbuild-essential-arm64); tools/setup/cross-arm64.sh drives it and docs/cross-build.md says how.
#
# The arm64 libraries come from one of two places:
#   * a sysroot (what cross-arm64.sh makes, in out/arm64-sysroot): pass -DRETRACE_ARM64_SYSROOT=DIR
#     or set the environment variable of that name; the host's packages are left alone.
#   * multiarch (`dpkg --add-architecture arm64`, `apt-get install libfoo-dev:arm64`): leave
#     RETRACE_ARM64_SYSROOT unset; the libraries are in /usr/lib/aarch64-linux-gnu.
#
# Programs built here run on the host through qemu-user (CMAKE_CROSSCOMPILING_EMULATOR), so
# gtest_discover_tests and ctest work as in a native build.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)

if(NOT RETRACE_ARM64_SYSROOT AND DEFINED ENV{RETRACE_ARM64_SYSROOT})
  set(RETRACE_ARM64_SYSROOT "$ENV{RETRACE_ARM64_SYSROOT}")
endif()
# try_compile projects read this file again: hand them the choice.
list(APPEND CMAKE_TRY_COMPILE_PLATFORM_VARIABLES RETRACE_ARM64_SYSROOT)

find_program(RETRACE_QEMU_AARCH64 qemu-aarch64)
if(RETRACE_ARM64_SYSROOT)
  get_filename_component(RETRACE_ARM64_SYSROOT "${RETRACE_ARM64_SYSROOT}" ABSOLUTE)
  set(CMAKE_SYSROOT "${RETRACE_ARM64_SYSROOT}")
  set(_retrace_pc "${CMAKE_SYSROOT}/usr/lib/aarch64-linux-gnu/pkgconfig")
  set(ENV{PKG_CONFIG_LIBDIR} "${_retrace_pc}:${CMAKE_SYSROOT}/usr/lib/pkgconfig:${CMAKE_SYSROOT}/usr/share/pkgconfig")
  set(ENV{PKG_CONFIG_SYSROOT_DIR} "${CMAKE_SYSROOT}")
  set(_retrace_qemu_root "${CMAKE_SYSROOT}")
else()
  # Multiarch: the cross libc lives in /usr/aarch64-linux-gnu, everything else in
  # /usr/lib/aarch64-linux-gnu, found through CMAKE_LIBRARY_ARCHITECTURE.
  set(CMAKE_FIND_ROOT_PATH /usr/aarch64-linux-gnu /)
  set(ENV{PKG_CONFIG_LIBDIR} "/usr/lib/aarch64-linux-gnu/pkgconfig:/usr/share/pkgconfig")
  unset(ENV{PKG_CONFIG_SYSROOT_DIR})
  set(_retrace_qemu_root /usr/aarch64-linux-gnu)
endif()
if(RETRACE_QEMU_AARCH64)
  set(CMAKE_CROSSCOMPILING_EMULATOR "${RETRACE_QEMU_AARCH64};-L;${_retrace_qemu_root}")
endif()

# Libraries and headers only from the target; programs (pkg-config, protoc) from the host.
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
