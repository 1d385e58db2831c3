# install() rules: `cmake --install BUILD [--prefix P]` and the Debian package (RetracePackaging.cmake)
# lay out
#   bin/retrace                         (and bin/retrace-train with libtorch, tools build)
#   share/retrace/models/               the shipped models, their metrics and licences
#   share/retrace/config/               the configs, model paths pointing at share/retrace/models
#   share/retrace/plots/                the plotting scripts (bench pipeline, eval, mine)
#   lib/systemd/system/retrace.service  the unit, ExecStart naming bin/retrace
#   share/doc/retrace/                  README.md and docs/*.md
# `retrace` finds share/retrace from its own location (tools/retrace/script_path.h). The configs and
# the unit name the configured prefix (CMAKE_INSTALL_PREFIX): configure with the prefix you install to.
set(RETRACE_SYSTEMD_UNITDIR "lib/systemd/system" CACHE STRING
  "Where the systemd unit is installed, relative to CMAKE_INSTALL_PREFIX")
set(RETRACE_INSTALL_DATADIR ${CMAKE_INSTALL_DATADIR}/retrace)
set(RETRACE_INSTALL_FULL_DATADIR ${CMAKE_INSTALL_FULL_DATADIR}/retrace)
if(IS_ABSOLUTE "${RETRACE_SYSTEMD_UNITDIR}")
  set(RETRACE_SYSTEMD_UNIT_DIR ${RETRACE_SYSTEMD_UNITDIR})
else()
  set(RETRACE_SYSTEMD_UNIT_DIR ${CMAKE_INSTALL_PREFIX}/${RETRACE_SYSTEMD_UNITDIR})
endif()

install(TARGETS retrace RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
if(TARGET retrace-train)
  install(TARGETS retrace-train RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
endif()

# LICENSE.*: the licences of weights the models derive from (the place model's backbone: nsfwjs, MIT).
file(GLOB RETRACE_SHIPPED_MODELS ${PROJECT_SOURCE_DIR}/models/shipped/*.safetensors
  ${PROJECT_SOURCE_DIR}/models/shipped/*.metrics.csv ${PROJECT_SOURCE_DIR}/models/shipped/LICENSE.*)
install(FILES ${RETRACE_SHIPPED_MODELS} DESTINATION ${RETRACE_INSTALL_DATADIR}/models)

# The configs name the models relative to themselves (../models/shipped/ in the source tree) or by
# the /usr/local path of a hand install (vehicle.toml); the installed copies name share/retrace.
# stress.toml is left out: it reads models that tools/setup/bench-stress.sh makes under out/.
file(GLOB RETRACE_CONFIGS RELATIVE ${PROJECT_SOURCE_DIR}/config ${PROJECT_SOURCE_DIR}/config/*.toml)
list(REMOVE_ITEM RETRACE_CONFIGS stress.toml)
set(RETRACE_CONFIG_OUT ${PROJECT_BINARY_DIR}/install/config)
foreach(config IN LISTS RETRACE_CONFIGS)
  set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/config/${config})
  file(READ ${PROJECT_SOURCE_DIR}/config/${config} text)
  string(REPLACE "\"../models/shipped/" "\"../models/" text "${text}")
  string(REPLACE "\"/usr/local/share/retrace/" "\"${RETRACE_INSTALL_FULL_DATADIR}/" text "${text}")
  set(old "")
  if(EXISTS ${RETRACE_CONFIG_OUT}/${config})
    file(READ ${RETRACE_CONFIG_OUT}/${config} old)
  endif()
  if(NOT old STREQUAL text)
    file(WRITE ${RETRACE_CONFIG_OUT}/${config} "${text}")
  endif()
  install(FILES ${RETRACE_CONFIG_OUT}/${config} DESTINATION ${RETRACE_INSTALL_DATADIR}/config)
endforeach()
install(FILES ${PROJECT_SOURCE_DIR}/config/aravis-fake-can.log DESTINATION ${RETRACE_INSTALL_DATADIR}/config)
install(DIRECTORY ${PROJECT_SOURCE_DIR}/config/worlds DESTINATION ${RETRACE_INSTALL_DATADIR}/config
  FILES_MATCHING PATTERN "*.toml")

install(DIRECTORY ${PROJECT_SOURCE_DIR}/tools/plots/ DESTINATION ${RETRACE_INSTALL_DATADIR}/plots
  FILES_MATCHING PATTERN "*.py")

configure_file(${PROJECT_SOURCE_DIR}/tools/deploy/retrace.service.in ${PROJECT_BINARY_DIR}/install/retrace.service
  @ONLY)
install(FILES ${PROJECT_BINARY_DIR}/install/retrace.service DESTINATION ${RETRACE_SYSTEMD_UNITDIR})

file(GLOB RETRACE_DOCS ${PROJECT_SOURCE_DIR}/docs/*.md)
install(FILES ${PROJECT_SOURCE_DIR}/README.md ${RETRACE_DOCS} DESTINATION ${CMAKE_INSTALL_DOCDIR})
