# Optional libraries: each has a cache option RETRACE_WITH_<NAME> = AUTO (use it if found), ON (fail
# if missing) or OFF, and the build reads RETRACE_<NAME>_ENABLED.
#
#   retrace_optional_begin(NAME "what it is for")   declares the option; true in RETRACE_LOOK_FOR
#                                                   unless it is OFF, so the caller looks only then
#   retrace_optional_end(NAME FOUND "library" "Debian packages" "what is left out without it")
#                                                   sets RETRACE_<NAME>_ENABLED and says so
macro(retrace_optional_begin name purpose)
  set(RETRACE_WITH_${name} AUTO CACHE STRING "${purpose}: AUTO, ON or OFF")
  set(RETRACE_${name}_ENABLED OFF)
  if(RETRACE_WITH_${name} STREQUAL "OFF")
    set(RETRACE_LOOK_FOR FALSE)
  else()
    set(RETRACE_LOOK_FOR TRUE)
  endif()
endmacro()

macro(retrace_optional_end name found library packages without)
  if(NOT RETRACE_WITH_${name} STREQUAL "OFF")
    if(${found})
      set(RETRACE_${name}_ENABLED ON)
    elseif(RETRACE_WITH_${name} STREQUAL "ON")
      message(FATAL_ERROR "RETRACE_WITH_${name}=ON but ${library} was not found (apt-get install ${packages})")
    else()
      message(STATUS "retrace: ${library} not found, ${without} (apt-get install ${packages})")
    endif()
  endif()
endmacro()
