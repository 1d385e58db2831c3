# Compiler flags shared by every target: warnings, sanitizers, and whether fuzz targets can build.
add_compile_options(-Wall -Wextra -Wpedantic -Wnon-virtual-dtor)
# GCC can limit shadowing warnings to locals; clang has no such mode and would warn on every member.
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  add_compile_options(-Wshadow=local)
endif()
if(RETRACE_WERROR)
  add_compile_options(-Werror)
endif()

if(RETRACE_SANITIZE)
  add_compile_options(-fsanitize=${RETRACE_SANITIZE} -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=${RETRACE_SANITIZE})
  # libgomp is not built with ThreadSanitizer, so TSan cannot see the barriers of Eigen's OpenMP
  # GEMM (the reference engine) and reports every one of its threads' writes as a race: under TSan
  # Eigen runs single-threaded. oneDNN's own OpenMP threads run uninstrumented code TSan does not
  # see (docs/reliability.md, "Sanitizers").
  if(RETRACE_SANITIZE MATCHES "thread")
    add_compile_definitions(EIGEN_DONT_PARALLELIZE)
  endif()
endif()

# libFuzzer needs clang. AUTO builds fuzz targets only when the compiler is clang.
set(RETRACE_FUZZ_ENABLED OFF)
if(CMAKE_CXX_COMPILER_ID STREQUAL "Clang" AND NOT RETRACE_FUZZ STREQUAL "OFF")
  set(RETRACE_FUZZ_ENABLED ON)
elseif(RETRACE_FUZZ STREQUAL "ON")
  message(FATAL_ERROR "RETRACE_FUZZ=ON needs clang (configure with the 'fuzz' preset)")
endif()

# retrace_fuzz_library(NAME SOURCES files... LIBS libs...) — parser sources compiled again with
# coverage instrumentation for the fuzz targets (libFuzzer only learns from code built so).
function(retrace_fuzz_library name)
  cmake_parse_arguments(ARG "" "" "SOURCES;LIBS" ${ARGN})
  add_library(${name} STATIC ${ARG_SOURCES})
  target_compile_options(${name} PRIVATE -fsanitize=fuzzer-no-link,address,undefined)
  target_link_libraries(${name} PUBLIC ${ARG_LIBS})
endfunction()

# retrace_fuzz_target(NAME SOURCE LIBS...) — a libFuzzer binary, built only when fuzzing is enabled.
function(retrace_fuzz_target name source)
  if(RETRACE_FUZZ_ENABLED)
    add_executable(${name} ${source})
    target_compile_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_options(${name} PRIVATE -fsanitize=fuzzer,address,undefined)
    target_link_libraries(${name} PRIVATE ${ARGN})
  endif()
endfunction()
