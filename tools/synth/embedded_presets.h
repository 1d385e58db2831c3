// The preset world files compiled into the binary; the array is generated at build time from
// tools/synth/presets/*.toml by embed_presets.cmake, so the files and the binary cannot disagree.
#pragma once

namespace retrace::tools::synth {

struct EmbeddedPreset {
  const char* name;  // file name without ".toml"
  const char* text;
};

extern const EmbeddedPreset kEmbeddedPresets[];
extern const int kEmbeddedPresetCount;

}  // namespace retrace::tools::synth
