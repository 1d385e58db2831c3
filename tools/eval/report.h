// `retrace report`: one HTML page from the output folders of `retrace eval place|pose|loop|drift`
// — their tables (the CSV files), figures (the PNGs their matplotlib scripts drew) and the exact
// command each one recorded in its JSON.
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "platform/result.h"

namespace retrace::tools::eval {

// The kinds of eval output a report knows, by the JSON file that marks a folder as one.
struct ReportSection {
  std::string json;                 // "loop_eval.json"
  std::string title;                // "Loop closure"
  std::vector<std::string> tables;  // CSV files, in page order
  std::vector<std::string> figures; // PNG files
};
const std::vector<ReportSection>& report_sections();

// HTML-escapes &, <, >, " and '.
std::string html_escape(std::string_view text);
// A CSV (header + rows, no quoting, as the evals write) as an HTML table; numbers with a fraction
// shown with 3 decimals.
std::string csv_to_html_table(std::string_view csv);

// Writes DIR/index.html and copies the figures next to it (so the folder is self-contained).
// Every input must be a folder holding at least one known eval output. Returns the page's path.
platform::Result<std::string> write_report(const std::vector<std::string>& inputs, const std::string& out_dir,
                                           const std::string& command);

}  // namespace retrace::tools::eval
