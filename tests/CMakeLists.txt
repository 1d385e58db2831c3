# retrace_test(NAME SOURCES... LIBS libs...) — one GoogleTest binary registered with CTest.
function(retrace_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_executable(${name} ${ARG_SOURCES})
  target_link_libraries(${name} PRIVATE ${ARG_LIBS} retrace_test_support GTest::gtest_main GTest::gmock)
  gtest_discover_tests(${name} TEST_PREFIX "${name}." DISCOVERY_TIMEOUT 60 PROPERTIES ENVIRONMENT "RETRACE_BIN=$<TARGET_FILE:retrace>;OMP_WAIT_POLICY=passive")
endfunction()

add_subdirectory(support)
add_subdirectory(platform)
add_subdirectory(drivers)
add_subdirectory(models)
add_subdirectory(pipeline)
add_subdirectory(tools)

# Every subcommand answers --help (CI smoke-runs each binary's help, as the conventions ask).
add_test(NAME cli_help COMMAND retrace --help)
foreach(subcommand synth replay mine)
  add_test(NAME cli_help_${subcommand} COMMAND retrace ${subcommand} --help)
endforeach()
