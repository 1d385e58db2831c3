// `retrace eval drift EVENTS.jsonl RECORDING`: odometry drift with and without the replay's accepted
// loop closures (docs/evaluation.md). Dead-reckons the CAN odometry at the keyframes, adds each
// accepted loop closure's relative pose to a pose graph, optimises it (Ceres) by plain least squares
// and with the robust back end (Cauchy loss and chi-square gating of loop edges), and reports the ATE
// of dead reckoning and of both against ground truth; writes DIR/drift_eval.{json,csv} and
// DIR/drift.png. --robust picks the back end whose result is "odometry+loop_closures".
#include <map>
#include <memory>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "drivers/recording/recording.h"
#include "platform/log.h"
#include "platform/text.h"
#include "tools/eval/drift/drift.h"
#include "tools/eval/eval_commands.h"
#include "tools/eval/eval_output.h"
#include "tools/eval/loop_eval.h"

namespace retrace::tools {

namespace {

nlohmann::json xy_path(const std::vector<Eigen::Vector3d>& points) {
  nlohmann::json path = nlohmann::json::array();
  for (const auto& p : points) path.push_back({p.x(), p.y()});
  return path;
}

}  // namespace

void add_eval_drift_command(CLI::App& eval_app, int& exit_code) {
  struct Args {
    std::string events;
    std::string recording;
    std::string out = "drift_eval";
    bool plot = true;
    std::string robust = "on";
    eval::drift::PoseGraphOptions graph;
  };
  auto args = std::make_shared<Args>();
  auto* cmd = eval_app.add_subcommand(
      "drift", "Odometry drift (ATE) without and with the accepted loop closures, by pose-graph optimisation");
  cmd->add_option("events", args->events, "Events file (JSON lines, docs/events.md)")->required();
  cmd->add_option("recording", args->recording, "The replayed recording (CAN log and groundtruth.tum)")->required();
  auto& graph = args->graph;
  cmd->add_option("--odometry-sigma-m", graph.odometry_sigma_m, "Odometry edge position sigma, fixed part")
      ->capture_default_str();
  cmd->add_option("--odometry-sigma-per-m", graph.odometry_sigma_per_m, "... growing per metre of the step")
      ->capture_default_str();
  cmd->add_option("--odometry-sigma-yaw-rad", graph.odometry_sigma_yaw_rad, "Odometry edge yaw sigma, fixed part")
      ->capture_default_str();
  cmd->add_option("--odometry-sigma-yaw-per-m", graph.odometry_sigma_yaw_per_m, "... growing per metre of the step")
      ->capture_default_str();
  cmd->add_option("--loop-sigma-m", graph.loop_sigma_m, "Loop-closure position sigma")->capture_default_str();
  cmd->add_option("--loop-sigma-yaw-rad", graph.loop_sigma_yaw_rad, "Loop-closure yaw sigma")->capture_default_str();
  cmd->add_option("--loop-robust-scale", graph.loop_robust_scale,
                  "Cauchy loss scale on loop edges, in standard deviations")
      ->capture_default_str();
  cmd->add_option(
         "--robust", args->robust,
         "Back end of the reported estimate: on = Cauchy loss plus chi-square gating of loop edges "
         "(one false closure cannot bend the trajectory), off = plain least squares; both are reported")
      ->check(CLI::IsMember({"on", "off"}))
      ->capture_default_str();
  cmd->add_option(
         "--chi2-gate", graph.chi2_gate,
         "Robust: loop edges whose whitened squared residual exceeds this after optimisation are dropped "
         "(chi-square, 3 dof; 11.345 = 99 %)")
      ->capture_default_str();
  cmd->add_option("--out", args->out, "Output folder")->capture_default_str();
  cmd->add_flag("!--no-plot", args->plot, "Do not draw drift.png");
  cmd->callback([args, &exit_code] {
    auto log = platform::logger("eval");
    auto fail = [&](const std::string& message) {
      log->error("{}", message);
      exit_code = 1;
    };
    const auto& g = args->graph;
    for (const auto& [name, value] :
         {std::pair{"--odometry-sigma-m", g.odometry_sigma_m},
          std::pair{"--odometry-sigma-yaw-rad", g.odometry_sigma_yaw_rad},
          std::pair{"--loop-sigma-m", g.loop_sigma_m},
          std::pair{"--loop-sigma-yaw-rad", g.loop_sigma_yaw_rad},
          std::pair{"--loop-robust-scale", g.loop_robust_scale}, std::pair{"--chi2-gate", g.chi2_gate}}) {
      if (!(value > 0)) return fail(fmt::format("{}: expected > 0, got {}", name, value));
    }
    if (!(g.odometry_sigma_per_m >= 0) || !(g.odometry_sigma_yaw_per_m >= 0)) {
      return fail("--odometry-sigma-per-m, --odometry-sigma-yaw-per-m: expected >= 0");
    }
    auto replay = eval::open_replay(args->events, args->recording);
    if (!replay) return fail(replay.message());
    const drivers::recording::Recording* recording = &replay->recording;
    const eval::EventLog* events = &replay->events;

    // Nodes: every keyframe the log names, in time order (one session: keyed by time).
    std::map<platform::TimeNs, std::size_t> node_of;
    for (const auto& k : events->keyframes) node_of[k.t_ns] = 0;
    for (const auto& e : events->loop_closures) {
      node_of[e.query.t_ns] = 0;
      node_of[e.match.t_ns] = 0;
    }
    if (node_of.size() < 2) return fail(fmt::format("{}: fewer than 2 keyframes, nothing to evaluate", args->events));
    std::vector<platform::TimeNs> times;
    for (auto& [t, index] : node_of) {
      index = times.size();
      times.push_back(t);
    }
    auto odometry = eval::drift::dead_reckon(*recording, times);
    if (!odometry) return fail(odometry.message());
    auto T_vehicle_cam = eval::drift::groundtruth_camera_on_vehicle(recording->info());
    if (!T_vehicle_cam) return fail(fmt::format("{}/{}", args->recording, T_vehicle_cam.message()));

    std::vector<Eigen::Vector3d> truth;
    for (platform::TimeNs t : times) {
      auto pose = recording->groundtruth().at(t);
      if (!pose) return fail(fmt::format("{}: keyframe at t_ns {}: {}", args->recording, t, pose.message()));
      truth.push_back(pose->t);
    }
    std::vector<eval::drift::LoopConstraint> loops;
    int accepted_without_pose = 0;
    for (const auto& e : events->loop_closures) {
      if (!e.accepted) continue;
      if (!e.relative_pose) {
        ++accepted_without_pose;
        continue;
      }
      const auto& cameras = recording->info().cameras;
      const auto extrinsics = [&](int camera) -> const platform::Pose* {
        return camera >= 0 && camera < static_cast<int>(cameras.size())
                   ? &cameras[static_cast<std::size_t>(camera)].T_vehicle_cam
                   : nullptr;
      };
      const platform::Pose* query_cam = extrinsics(e.query.camera);
      const platform::Pose* match_cam = extrinsics(e.match.camera);
      if (query_cam == nullptr || match_cam == nullptr) {
        return fail(fmt::format("{}: a loop closure names camera {} or {}, which {} does not have",
                                args->events, e.query.camera, e.match.camera, args->recording));
      }
      // One camera: the ground-truth camera's extrinsics, as before; a rig: each view's own.
      const bool one_camera = e.query.camera == 0 && e.match.camera == 0;
      loops.push_back({node_of.at(e.match.t_ns), node_of.at(e.query.t_ns),
                       one_camera
                           ? eval::drift::vehicle_relative_pose(*e.relative_pose, *T_vehicle_cam)
                           : eval::drift::vehicle_relative_pose(*e.relative_pose, *query_cam, *match_cam)});
    }
    if (accepted_without_pose > 0) {
      log->warn("{} accepted loop closures have no relative_pose and are left out", accepted_without_pose);
    }

    auto camera_path = [&](const std::vector<eval::drift::Pose2>& vehicle) {
      std::vector<Eigen::Vector3d> out;
      for (const auto& p : vehicle) out.push_back(eval::drift::camera_position(p, *T_vehicle_cam));
      return out;
    };
    auto odometry_ate = eval::drift::absolute_trajectory_error(camera_path(*odometry), truth, /*planar=*/true);
    if (!odometry_ate) return fail(odometry_ate.message());

    const std::string command = eval::command_line(
        {"retrace", "eval", "drift", args->events, args->recording, "--odometry-sigma-m",
         fmt::format("{}", g.odometry_sigma_m), "--odometry-sigma-per-m", fmt::format("{}", g.odometry_sigma_per_m),
         "--odometry-sigma-yaw-rad", fmt::format("{}", g.odometry_sigma_yaw_rad), "--odometry-sigma-yaw-per-m",
         fmt::format("{}", g.odometry_sigma_yaw_per_m), "--loop-sigma-m", fmt::format("{}", g.loop_sigma_m),
         "--loop-sigma-yaw-rad", fmt::format("{}", g.loop_sigma_yaw_rad), "--loop-robust-scale",
         fmt::format("{}", g.loop_robust_scale), "--robust", args->robust, "--chi2-gate",
         fmt::format("{}", g.chi2_gate), "--out", args->out});
    nlohmann::json j;
    j["command"] = command;
    j["events"] = args->events;
    j["recording"] = args->recording;
    j["options"] = {{"odometry_sigma_m", g.odometry_sigma_m},
                    {"odometry_sigma_per_m", g.odometry_sigma_per_m},
                    {"odometry_sigma_yaw_rad", g.odometry_sigma_yaw_rad},
                    {"odometry_sigma_yaw_per_m", g.odometry_sigma_yaw_per_m},
                    {"loop_sigma_m", g.loop_sigma_m},
                    {"loop_sigma_yaw_rad", g.loop_sigma_yaw_rad},
                    {"loop_robust_scale", g.loop_robust_scale},
                    {"robust", args->robust == "on"},
                    {"chi2_gate", g.chi2_gate},
                    {"alignment", "SE(2), ground plane"}};
    j["counts"] = {{"nodes", times.size()},
                   {"loop_closures", loops.size()},
                   {"accepted_without_relative_pose", accepted_without_pose}};
    j["ground_truth_xy"] = xy_path(truth);
    std::string csv = "estimate,nodes,loop_closures,ate_rmse_m,ate_mean_m,ate_max_m\n";
    auto add_estimate = [&](const std::string& name, const eval::drift::AteResult& ate, std::size_t n_loops) {
      j["estimates"].push_back({{"estimate", name},
                                {"loop_closures", n_loops},
                                {"ate_rmse_m", ate.rmse_m},
                                {"ate_mean_m", ate.mean_m},
                                {"ate_max_m", ate.max_m},
                                {"aligned_xy", xy_path(ate.aligned)}});
      csv += fmt::format("{},{},{},{:.6f},{:.6f},{:.6f}\n", name, times.size(), n_loops, ate.rmse_m, ate.mean_m,
                         ate.max_m);
      fmt::print("{:<26} ATE RMSE {:8.3f} m   mean {:8.3f} m   max {:8.3f} m   ({} nodes, {} loop closures)\n", name,
                 ate.rmse_m, ate.mean_m, ate.max_m, times.size(), n_loops);
    };
    add_estimate("odometry", *odometry_ate, 0);
    j["ate_rmse_m"]["dead_reckoning"] = odometry_ate->rmse_m;
    j["loops"] = nlohmann::json::array();
    for (const auto& l : loops) j["loops"].push_back({l.from, l.to});
    if (!eval::drift::pose_graph_available()) {
      log->warn("this build has no Ceres: reporting odometry alone (apt-get install libceres-dev, reconfigure)");
      j["pose_graph"] = "unavailable: built without Ceres";
    } else if (loops.empty()) {
      log->warn("no accepted loop closure with a relative pose: nothing to optimise");
      j["pose_graph"] = "no loop closures";
    } else {
      // Both back ends, so the output shows what robustness buys; --robust picks the one reported as
      // "odometry+loop_closures" (and its ate_reduction), the other follows under its own name.
      const bool robust_first = args->robust == "on";
      for (const bool robust : {robust_first, !robust_first}) {
        eval::drift::PoseGraphOptions options = g;
        options.robust = robust;
        auto optimised = eval::drift::optimise_pose_graph(*odometry, loops, options);
        if (!optimised) return fail(optimised.message());
        auto ate =
            eval::drift::absolute_trajectory_error(camera_path(optimised->nodes), truth, /*planar=*/true);
        if (!ate) return fail(ate.message());
        const std::string mode = robust ? "robust" : "plain";
        add_estimate(robust == robust_first ? "odometry+loop_closures" : "odometry+loop_closures:" + mode,
                     *ate, loops.size() - optimised->rejected.size());
        j["estimates"].back()["back_end"] = mode;
        j["ate_rmse_m"][mode] = ate->rmse_m;
        nlohmann::json back_end = {{"summary", optimised->summary},
                                   {"solves", optimised->solves},
                                   {"loop_chi2", optimised->loop_chi2}};
        if (robust) {
          back_end["rejected_loops"] = optimised->rejected;
          fmt::print(
              "  robust back end: {} of {} loop closures rejected by the chi-square gate ({}), {} solves\n",
              optimised->rejected.size(), loops.size(), g.chi2_gate, optimised->solves);
        }
        j["back_ends"][mode] = back_end;
        if (robust == robust_first) {
          j["pose_graph"] = optimised->summary;
          j["ate_reduction"] = odometry_ate->rmse_m > 0 ? 1.0 - ate->rmse_m / odometry_ate->rmse_m : 0.0;
          fmt::print("ATE reduced by {:.1f}% with the {} back end ({})\n",
                     100.0 * j["ate_reduction"].get<double>(), mode, optimised->summary);
        }
      }
      fmt::print("ATE RMSE: dead reckoning {:.3f} m, plain {:.3f} m, robust {:.3f} m\n",
                 j["ate_rmse_m"]["dead_reckoning"].get<double>(), j["ate_rmse_m"]["plain"].get<double>(),
                 j["ate_rmse_m"]["robust"].get<double>());
    }
    for (auto status : {eval::make_output_folder(args->out), eval::write_json_file(args->out + "/drift_eval.json", j),
                        eval::write_text_file(args->out + "/drift_eval.csv", csv)}) {
      if (!status) return fail(status.message());
    }
    fmt::print("results: {0}/drift_eval.json, {0}/drift_eval.csv\n", args->out);
    if (args->plot && eval::draw_plot("plot_drift.py", {args->out + "/drift_eval.json", args->out + "/drift.png"})) {
      fmt::print("trajectory figure: {}/drift.png\n", args->out);
    }
  });
}

}  // namespace retrace::tools
