// `retrace report --out DIR EVAL_DIR...`: one HTML page of eval outputs (see report.h).
#include <memory>

#include <fmt/format.h>

#include "platform/log.h"
#include "tools/eval/eval_output.h"
#include "tools/eval/report.h"
#include "tools/retrace/commands.h"

namespace retrace::tools {

void add_report_command(CLI::App& app, int& exit_code) {
  struct Args {
    std::vector<std::string> inputs;
    std::string out = "report";
  };
  auto args = std::make_shared<Args>();
  auto* cmd = app.add_subcommand("report", "One HTML page with the tables, figures and commands of eval outputs");
  cmd->add_option("inputs", args->inputs, "Output folders of retrace eval place|pose|loop|drift")->required();
  cmd->add_option("--out", args->out, "Report folder (index.html and the figures)")->capture_default_str();
  cmd->callback([args, &exit_code] {
    std::vector<std::string> words = {"retrace", "report", "--out", args->out};
    words.insert(words.end(), args->inputs.begin(), args->inputs.end());
    auto page = eval::write_report(args->inputs, args->out, eval::command_line(words));
    if (!page) {
      platform::logger("report")->error("{}", page.message());
      exit_code = 1;
      return;
    }
    fmt::print("report: {}\n", *page);
  });
}

}  // namespace retrace::tools
