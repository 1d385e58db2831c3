# retrace synth: the procedural forest, rendered with OpenGL ES 3 through headless EGL.
set(SYNTH_PRESETS ${CMAKE_CURRENT_SOURCE_DIR}/presets/forest-small.toml ${CMAKE_CURRENT_SOURCE_DIR}/presets/forest-run.toml
                  ${CMAKE_CURRENT_SOURCE_DIR}/presets/forest-rig.toml)
set(SYNTH_PRESETS_CPP ${CMAKE_CURRENT_BINARY_DIR}/embedded_presets.cpp)
add_custom_command(
  OUTPUT ${SYNTH_PRESETS_CPP}
  COMMAND ${CMAKE_COMMAND} -DPRESET_DIR=${CMAKE_CURRENT_SOURCE_DIR}/presets -DOUT=${SYNTH_PRESETS_CPP}
          -P ${CMAKE_CURRENT_SOURCE_DIR}/embed_presets.cmake
  DEPENDS ${SYNTH_PRESETS} ${CMAKE_CURRENT_SOURCE_DIR}/embed_presets.cmake
  COMMENT "Embedding the synth presets")

add_library(retrace_synth
  meshes.cpp
  noise.cpp
  fisheye.cpp
  renderer.cpp
  roads.cpp
  route.cpp
  sensors.cpp
  shadows.cpp
  synth_command.cpp
  synth_run.cpp
  terrain.cpp
  textures.cpp
  world.cpp
  world_params.cpp
  ${SYNTH_PRESETS_CPP}
)
target_link_libraries(retrace_synth
  PUBLIC retrace_drivers retrace_platform CLI11::CLI11 opencv_core
  PRIVATE opencv_imgproc PkgConfig::EGL PkgConfig::GLES)
