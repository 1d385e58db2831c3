# Sourced by the evaluation scripts (eval-results.sh, eval-rigs.sh, eval-ground.sh, eval-lens.sh, eval-randomized.sh): sets `bin` and
# `random_model_bin`, building them into build/release first unless RETRACE_BIN names an existing
# retrace (the random-model tool is then the one in that build).
if [ -z "${RETRACE_BIN:-}" ]; then
  bash tools/setup/install-deps.sh
  bash tools/setup/build.sh release retrace retrace_random_model
fi
bin=${RETRACE_BIN:-build/release/tools/retrace/retrace}
random_model_bin=$(dirname "$bin")/../../models/retrace_random_model
