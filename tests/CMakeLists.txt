# A synthetic forest-small run (seed 7) generated once per test run, for the tests that need a real
# recording: they name it with `FOREST_SMALL` and find it at testing::forest_small_dir().
set(RETRACE_FOREST_SMALL ${CMAKE_BINARY_DIR}/testdata/forest-small-7)
# How the tests start `retrace` themselves; a cross build (cmake/toolchains/) goes through the emulator.
# A sanitizer build names another build's (RETRACE_TEST_RETRACE, the presets: the ci build's), so
# it does not build `retrace` and every tool behind it a second and third time.
set(RETRACE_TEST_RETRACE "" CACHE FILEPATH "retrace binary the tests start (empty: this build's)")
set(RETRACE_TEST_BIN "$<TARGET_FILE:retrace>")
if(RETRACE_TEST_RETRACE)
  set(RETRACE_TEST_BIN "${RETRACE_TEST_RETRACE}")
endif()
if(CMAKE_CROSSCOMPILING_EMULATOR)
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR "' '" emulator)
  file(GENERATE OUTPUT ${CMAKE_BINARY_DIR}/retrace-emulated
    CONTENT "#!/bin/sh\nexec '${emulator}' '$<TARGET_FILE:retrace>' \"$@\"\n"
    FILE_PERMISSIONS OWNER_READ OWNER_WRITE OWNER_EXECUTE GROUP_READ GROUP_EXECUTE WORLD_READ WORLD_EXECUTE)
  set(RETRACE_TEST_BIN ${CMAKE_BINARY_DIR}/retrace-emulated)
endif()
add_test(NAME fixture.forest_small
  COMMAND sh -c "rm -rf '${RETRACE_FOREST_SMALL}' && '${RETRACE_TEST_BIN}' synth --preset forest-small --seed 7 --out '${RETRACE_FOREST_SMALL}'")
set_tests_properties(fixture.forest_small PROPERTIES FIXTURES_SETUP forest_small)

# retrace_test(NAME SOURCES... LIBS libs... [FOREST_SMALL] [LOCK resource]) — one GoogleTest binary
# registered with CTest. LOCK: its tests never run beside another test holding the same lock (a
# fixed port, such as GigE Vision's control port on loopback).
function(retrace_test name)
  cmake_parse_arguments(ARG "FOREST_SMALL" "LOCK" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} retrace_test_support GTest::gtest_main GTest::gmock)
  if(TARGET retrace_test_opencv_serial)
    target_link_libraries(${name} PRIVATE retrace_test_opencv_serial)
  endif()
  # One ENVIRONMENT entry only: gtest_discover_tests splits a list of them. The test support library
  # knows the rest (tests/support/test_support.h).
  set(properties ENVIRONMENT "RETRACE_BIN=${RETRACE_TEST_BIN}")
  if(ARG_FOREST_SMALL)
    list(APPEND properties FIXTURES_REQUIRED forest_small)
  endif()
  if(ARG_LOCK)
    list(APPEND properties RESOURCE_LOCK ${ARG_LOCK})
  endif()
  gtest_discover_tests(${name} TEST_PREFIX "${name}." DISCOVERY_TIMEOUT 60 PROPERTIES ${properties})
endfunction()

add_subdirectory(support)
add_subdirectory(platform)
add_subdirectory(drivers)
add_subdirectory(models)
add_subdirectory(pipeline)
add_subdirectory(tools)

# Every subcommand answers --help (CI smoke-runs each binary's help: docs/architecture.md, "A
# subcommand").
add_test(NAME cli_help COMMAND retrace --help)
set(subcommands synth replay record run mine eval quantize bench model)
if(RETRACE_TORCH_ENABLED)
  list(APPEND subcommands train)
  add_test(NAME cli_help_retrace_train COMMAND retrace-train --help)
  if(RETRACE_DNNL_ENABLED)
    add_test(NAME cli_help_retrace_bench_torch COMMAND retrace-bench-torch --help)
  endif()
endif()
foreach(subcommand ${subcommands})
  add_test(NAME cli_help_${subcommand} COMMAND retrace ${subcommand} --help)
endforeach()
add_test(NAME cli_help_random_model COMMAND retrace_random_model --help)
add_test(NAME cli_help_bench_database COMMAND retrace bench database --help)
add_test(NAME cli_help_bench_encode COMMAND retrace bench encode --help)
add_test(NAME cli_help_bench_pipeline COMMAND retrace bench pipeline --help)
