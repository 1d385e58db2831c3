// The HTML report of `retrace report`; see report.h.
#include "tools/eval/report.h"

#include <filesystem>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "platform/text.h"
#include "tools/eval/eval_output.h"

namespace retrace::tools::eval {

namespace fs = std::filesystem;

const std::vector<ReportSection>& report_sections() {
  static const std::vector<ReportSection> sections = {
      {"place_eval.json", "Place recognition (eval place)", {"place_eval.csv"}, {"pr.png"}},
      {"pose_eval.json", "Relative pose regression (eval pose)", {"pose_eval.csv"}, {"pose_errors.png"}},
      {"loop_eval.json",
       "Causal loop closure (eval loop)",
       {"loop_eval.csv", "loop_outcomes.csv", "loop_levels.csv"},
       {"loop.png"}},
      {"drift_eval.json", "Drift reduction (eval drift)", {"drift_eval.csv"}, {"drift.png"}},
  };
  return sections;
}

std::string html_escape(std::string_view text) {
  std::string out;
  for (char c : text) {
    switch (c) {
      case '&': out += "&amp;"; break;
      case '<': out += "&lt;"; break;
      case '>': out += "&gt;"; break;
      case '"': out += "&quot;"; break;
      case '\'': out += "&#39;"; break;
      default: out += c;
    }
  }
  return out;
}

std::string csv_to_html_table(std::string_view csv) {
  platform::LineReader lines(csv);
  std::string_view line;
  std::string out = "<table>\n";
  bool header = true;
  while (lines.next(line)) {
    if (platform::trim(line).empty()) continue;
    out += "<tr>";
    for (std::string_view field : platform::split(line, ',')) {
      std::string shown(field);
      const auto number = platform::parse_double(field);
      if (!header && number && field.find('.') != std::string_view::npos) shown = fmt::format("{:.3f}", *number);
      const char* cell = header ? "th" : "td";
      out += fmt::format("<{0}>{1}</{0}>", cell, html_escape(shown));
    }
    out += "</tr>\n";
    header = false;
  }
  return out + "</table>\n";
}

platform::Result<std::string> write_report(const std::vector<std::string>& inputs, const std::string& out_dir,
                                           const std::string& command) {
  if (inputs.empty()) return platform::make_error("report: expected at least one eval output folder");
  if (auto s = make_output_folder(out_dir); !s) return s.error();
  std::string body;
  int figure = 0;
  for (const std::string& input : inputs) {
    bool known = false;
    for (const ReportSection& section : report_sections()) {
      const fs::path json_path = fs::path(input) / section.json;
      if (!fs::exists(json_path)) continue;
      known = true;
      auto text = platform::read_file(json_path.string());
      if (!text) return platform::make_error("{}: cannot open", json_path.string());
      const auto j = nlohmann::json::parse(*text, nullptr, /*allow_exceptions=*/false);
      if (j.is_discarded() || !j.is_object()) return platform::make_error("{}: not valid JSON", json_path.string());
      const std::string made_by =
          j.contains("command") && j["command"].is_string() ? j["command"].get<std::string>() : "(not recorded)";
      body += fmt::format("<section>\n<h2>{}</h2>\n<p class=\"source\">{}</p>\n<pre>{}</pre>\n",
                          html_escape(section.title), html_escape(input), html_escape(made_by));
      for (const std::string& table : section.tables) {
        auto csv = platform::read_file((fs::path(input) / table).string());
        if (!csv) continue;  // an older output without this table
        body += fmt::format("<h3>{}</h3>\n{}", html_escape(table), csv_to_html_table(*csv));
      }
      for (const std::string& png : section.figures) {
        const fs::path from = fs::path(input) / png;
        if (!fs::exists(from)) {
          body += fmt::format("<p>({} was not drawn: run without --no-plot, with python3-matplotlib)</p>\n", png);
          continue;
        }
        const std::string name = fmt::format("fig{:02d}_{}", ++figure, png);
        std::error_code ec;
        fs::copy_file(from, fs::path(out_dir) / name, fs::copy_options::overwrite_existing, ec);
        if (ec) return platform::make_error("{}: cannot copy to {}: {}", from.string(), out_dir, ec.message());
        body += fmt::format("<figure><img src=\"{0}\" alt=\"{0}\"></figure>\n", html_escape(name));
      }
      body += "</section>\n";
    }
    if (!known) {
      std::string names;
      for (const ReportSection& s : report_sections()) {
        if (!names.empty()) names += ", ";
        names += s.json;
      }
      return platform::make_error("{}: no eval output found (expected one of {})", input, names);
    }
  }
  const std::string page = fmt::format(
      "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>Retrace evaluation report</title>\n"
      "<style>body{{font-family:sans-serif;max-width:1400px;margin:2em auto;}}"
      "table{{border-collapse:collapse;margin:0.5em 0;}}td,th{{border:1px solid #bbb;padding:2px 8px;"
      "text-align:right;}}th{{background:#eee;}}pre{{background:#f6f6f6;padding:0.5em;white-space:pre-wrap;}}"
      "img{{max-width:100%;}}.source{{color:#666;}}</style>\n</head>\n<body>\n<h1>Retrace evaluation report</h1>\n"
      "<p>Made by:</p><pre>{}</pre>\n{}</body>\n</html>\n",
      html_escape(command), body);
  const std::string path = (fs::path(out_dir) / "index.html").string();
  if (auto s = write_text_file(path, page); !s) return s.error();
  return path;
}

}  // namespace retrace::tools::eval
