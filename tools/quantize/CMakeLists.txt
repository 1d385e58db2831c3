# `retrace quantize` (docs/quantization.md): calibration, int8 model files, the int8-vs-fp32 report.
add_library(retrace_quantize quantize_command.cpp quant_report.cpp)
target_link_libraries(retrace_quantize PUBLIC retrace_eval retrace_models retrace_drivers retrace_platform CLI11::CLI11
  PRIVATE nlohmann_json::nlohmann_json)
