// carmd: the virtual-mirror angiography daemon (Wang et al., ISMAR 2012).
// Exit codes: 0 ok, 2 bad usage or bad input, 1 runtime failure.
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <CLI/CLI.hpp>
#include <atomic>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <string>
#include <vector>

#include "bench/bench_frame_path.hpp"
#include "bench/bench_instrument.hpp"
#include "bench/bench_register.hpp"
#include "bench/bench_render.hpp"
#include "soak/soak.hpp"
#include "core/error.hpp"
#include "daemon/commands.hpp"
#include "daemon/journal.hpp"
#include "daemon/progress_printer.hpp"
#include "daemon/pacs_command.hpp"
#include "daemon/register.hpp"
#include "registration/vessel_model_io.hpp"
#include "render/egl_context.hpp"
#include "drivers/hid_describe.hpp"

namespace {

std::atomic<bool> g_stop{false};

void onSignal(int) { g_stop = true; }

void installSignalHandlers() {
  struct sigaction sa {};
  sa.sa_handler = onSignal;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}

// A command that only groups subcommands: one of them is required.
CLI::App* addGroup(CLI::App& app, const std::string& name, const std::string& description) {
  CLI::App* group = app.add_subcommand(name, description);
  group->require_subcommand(1);
  return group;
}

// --set, worded once for every command that reads the configuration.
void addSetOption(CLI::App* cmd, std::vector<std::string>& sets) {
  cmd->add_option("--set", sets, "Any config key: --set section.key=TOML-value (repeatable)");
}

}  // namespace

int main(int argc, char** argv) {
  using namespace carmd;
  CLI::App app{"carmd: live X-ray angiography with a registered 3D vessel overlay and the virtual mirror "
               "(Wang et al., ISMAR 2012)"};
  app.require_subcommand(1);
  std::string log_level = "info";
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error or off")
      ->check(CLI::IsMember({"trace", "debug", "info", "warn", "error", "off"}));

  // carmd run
  RunFlags run;
  auto* run_cmd = app.add_subcommand("run", "Run the pipeline: sources -> overlay and mirror -> sinks");
  run_cmd->add_flag("--sim", run.sim, "Use the simulator for every device (fluoroscopy, C-arm, mirror input)");
  run_cmd->add_option("--config", run.config_path, "TOML file over the embedded default (`carmd config` prints it)")
      ->check(CLI::ExistingFile);
  run_cmd->add_option("--model", run.model_path,
                      "Vessel centerline model to overlay: .json (as `carmd sim export` writes), VTK .vtk or .vtp "
                      "polylines (default: the phantom's)");
  run_cmd->add_option("--volume", run.volume_path,
                      "Volume for the 3D layer (.mha/.mhd, .nrrd, .nii[.gz], DICOM series directory; "
                      "default: the phantom's)");
  run_cmd->add_option("--frames", run.frames, "Stop after N output frames (run.frames; 0: until SIGINT/SIGTERM)");
  run_cmd->add_option("--pacing", run.pacing, "realtime or step (run.pacing)")
      ->check(CLI::IsMember({"realtime", "step"}));
  run_cmd->add_option("--record", run.record_dir, "Write frames/NNNNNN.png, frames.jsonl and summary.json here");
  run_cmd->add_option("--record-raw", run.raw_record_dir,
                      "Keep every input here (raw frames, angulation, mirror input, the room's requests): "
                      "carmd replay DIR plays it again");
  run_cmd->add_flag("--overwrite", run.overwrite, "Replace a recording already in the --record directory");
  run_cmd->add_option("--encoding", run.encoding, "Colour depth encoding (overlay.encoding)")
      ->check(CLI::IsMember({"RGB", "RB", "HSI", "GRAY"}));
  run_cmd->add_option("--seed", run.seed, "Simulator seed (sim.seed)");
  run_cmd->add_option("--primary", run.primary_deg, "Primary angle, LAO + / RAO - (carm.primary_deg)");
  run_cmd->add_option("--secondary", run.secondary_deg, "Secondary angle, CRAN + / CAUD - (carm.secondary_deg)");
  addSetOption(run_cmd, run.sets);

  // carmd config
  std::optional<std::string> check_path;
  auto* config_cmd = app.add_subcommand("config", "Print the embedded default configuration, or check a file");
  config_cmd->add_option("--check", check_path, "Validate this TOML file and print the first problem");

  // carmd bench
  BenchFramePathFlags bench;
  auto* bench_cmd = addGroup(app, "bench", "Benchmarks (JSON on stdout)");
  auto* bench_frame = bench_cmd->add_subcommand("frame-path", "Per-frame composite cost (window/level + overlay + mirror)");
  bench_frame->add_option("--size", bench.size, "Frame width and height in pixels")->check(CLI::Range(64, 4096));
  bench_frame->add_option("--iterations", bench.iterations, "Timed frames")->check(CLI::Range(10, 100000));
  bench_frame->add_flag("--json", bench.json, "JSON only (the default prints JSON too)");

  BenchRenderFlags bench_render;
  auto* bench_render_cmd = bench_cmd->add_subcommand(
      "render", "ms per 3D layer: 256^3 and 512^3 phantoms at 512^2 and 1024^2, mirror off/on, vs brute force");
  bench_render_cmd->add_option("--iterations", bench_render.iterations, "Timed layers per case (median reported)")
      ->check(CLI::Range(1, 1000));
  bench_render_cmd->add_flag("--json", bench_render.json, "JSON only (the default prints JSON too)");
  bench_render_cmd->add_flag("--quick", bench_render.quick, "Only 256^3 at 512^2");
  bench_render_cmd->add_flag("--no-brute-force", bench_render.no_brute_force,
                             "Skip the brute-force reference (no ratios)");

  // carmd bench register
  BenchRegisterOptions bench_reg;
  bool bench_reg_json = false;
  bench_reg.shared_data_dir = std::getenv("CARMD_SHARED_DATA") ? std::getenv("CARMD_SHARED_DATA") : "../shared/data";
  auto* bench_reg_cmd = bench_cmd->add_subcommand(
      "register", "2D/3D registration evaluation: simulated conditions, capture range, real GE phantom (JSON + table)");
  bench_reg_cmd->add_flag("--json", bench_reg_json, "JSON only (default: the table, then the JSON)");
  bench_reg_cmd->add_flag("--quick", bench_reg.quick, "30 cases per condition (CI)");
  bench_reg_cmd->add_option("--cases", bench_reg.cases_per_condition, "Cases per condition (default 1000)")
      ->check(CLI::Range(10, 100000));
  bench_reg_cmd->add_option("--seed", bench_reg.seed, "Start poses, frame variants and noise");
  bench_reg_cmd->add_option("--shared", bench_reg.shared_data_dir,
                            "Shared real data (xa-phantom/); default $CARMD_SHARED_DATA or ../shared/data");
  bench_reg_cmd->add_option("--cases-out", bench_reg.cases_out,
                            "Write every simulated case (start, result, status, reason, fit figures) as JSON lines");

  // carmd bench instrument
  BenchInstrumentOptions bench_instr;
  auto* bench_instr_cmd = bench_cmd->add_subcommand(
      "instrument", "The live instrument's tip against the simulator's truth: within 1 mm, lost outside the vessels (JSON)");
  bench_instr_cmd->add_flag("--quick", bench_instr.quick, "Two views, a coarser advance");
  bench_instr_cmd->add_option("--seed", bench_instr.seed, "Phantom, noise and the registration error");
  bench_instr_cmd->add_option("--step-mm", bench_instr.step_mm, "How far the tip advances between frames")
      ->check(CLI::Range(0.05, 10.0));

  // carmd soak
  soak::SoakOptions soak_options;
  bool soak_json = false;
  auto* soak_cmd = app.add_subcommand(
      "soak", "The simulated pipeline at 30 fps under a seeded fault schedule, supervised: recovery, memory, files, "
              "frames live on stale geometry (JSON report; exit 1 if a limit is broken)");
  soak_cmd->add_option("--minutes", soak_options.minutes, "How long (the faults start after a 20 s warm-up)")
      ->check(CLI::Range(0.5, 1440.0));
  soak_cmd->add_option("--seed", soak_options.seed, "The fault schedule's and the simulator's seed");
  soak_cmd->add_flag("--json", soak_json, "The JSON report only (default: a summary line, then the JSON)");
  soak_cmd->add_option("--dir", soak_options.work_dir, "Work here and keep it (default: a temporary directory)");
  soak_cmd->add_option("--max-recovery-ms", soak_options.max_recovery_ms,
                       "The recovery limit judged (the issue's: 1000; a loaded CI machine: the quiet gap, 3000)")
      ->check(CLI::Range(1.0, 60000.0));
  soak_cmd->add_flag("--keep", soak_options.keep, "Keep the temporary directory (recordings, logs, the schedule)");
  addSetOption(soak_cmd, soak_options.sets);

  // carmd devices
  bool devices_json = false;
  auto* devices_cmd = app.add_subcommand("devices", "List V4L2, HID and USB devices this kernel offers");
  devices_cmd->add_flag("--json", devices_json, "JSON output");

  // carmd render
  RenderFlags render;
  auto* render_cmd = app.add_subcommand("render", "Render one 3D layer of a volume from the X-ray source to a PNG");
  render_cmd->add_option("--volume", render.volume_path, "Volume: .mha/.mhd, .nrrd, .nii[.gz] or a DICOM series directory")
      ->required();
  render_cmd->add_option("--out", render.out_path, "PNG to write")->required();
  render_cmd->add_option("--config", render.config_path, "TOML file over the embedded default")->check(CLI::ExistingFile);
  render_cmd->add_option("--primary", render.primary_deg, "Primary angle, LAO + / RAO -");
  render_cmd->add_option("--secondary", render.secondary_deg, "Secondary angle, CRAN + / CAUD -");
  render_cmd->add_option("--size", render.size, "Image width and height")->check(CLI::Range(16, 4096));
  render_cmd->add_option("--soi", render.soi, "Spot of interest x y z (LPS mm); default: the volume's centre")
      ->expected(3);
  render_cmd->add_flag("--no-mirror", render.no_mirror, "Without the virtual mirror");
  addSetOption(render_cmd, render.sets);

  // carmd xa info
  std::string xa_path;
  bool xa_frames_only = false;
  auto* xa_cmd = addGroup(app, "xa", "DICOM XA runs (recorded angiography)");
  auto* xa_info_cmd = xa_cmd->add_subcommand("info", "Frames, timing and C-arm geometry of an XA file, as JSON");
  xa_info_cmd->add_option("file", xa_path, "DICOM XA file")->required();
  xa_info_cmd->add_flag("--frames-only", xa_frames_only, "Decode frames and timing without requiring geometry");
  std::string xa_video_out;
  std::optional<std::string> xa_track_out;
  auto* xa_video_cmd = xa_cmd->add_subcommand(
      "to-video", "The run's frames as a lossless video (FFV1 in Matroska), its angulation as a track");
  xa_video_cmd->add_option("file", xa_path, "DICOM XA file")->required()->check(CLI::ExistingFile);
  xa_video_cmd->add_option("video", xa_video_out, "Output video (.mkv)")->required();
  xa_video_cmd->add_option("--track", xa_track_out, "Also write the angulation track (JSON lines) here");

  // carmd register
  RegisterOptions reg;
  bool reg_json = false;
  auto* reg_cmd = app.add_subcommand("register", "Register the vessel model to recorded XA views (jointly when several)");
  reg_cmd->add_option("--model", reg.model_path, "Centerlines: .vtk, .vtp or carmd .json")->required()->check(CLI::ExistingFile);
  reg_cmd->add_option("--dicom", reg.dicom_paths, "DICOM XA file(s) of the same static scene")->required()->check(CLI::ExistingFile);
  reg_cmd->add_option("--frame", reg.frame, "Frame index in every file (default: each run's middle frame)");
  reg_cmd->add_option("--pose", reg.pose_path, "Apply this pose (JSON with \"pose\": 4x4) without refining")
      ->check(CLI::ExistingFile);
  reg_cmd->add_option("--start", reg.start, "auto (machine, else global search) | machine | search");
  reg_cmd->add_flag("--json", reg_json, "JSON report on stdout (default: text)");

  // carmd replay
  RunFlags replay_flags;
  std::vector<std::string> replay_files;
  std::optional<std::string> replay_pose;
  auto* replay_cmd = app.add_subcommand("replay", "Run the whole pipeline on a recorded DICOM XA run or video file");
  replay_cmd->add_option("files", replay_files,
                         "DICOM XA run; two: a biplane pair (plane A, plane B), paired by time; one video file "
                         "(.mkv .mp4 .avi .mov .webm: needs --pose, takes --angulation); or a raw recording's "
                         "directory (carmd run --record-raw DIR: its own model, pose and configuration)")
      ->required()
      ->expected(1, 2)
      ->check(CLI::ExistingPath);
  replay_cmd->add_option("--model", replay_flags.model_path,
                         "Centerlines: .vtk, .vtp or carmd .json (needed but for a raw recording)")
      ->check(CLI::ExistingFile);
  replay_cmd->add_option("--pose", replay_pose, "Start pose (JSON \"pose\", e.g. from carmd register --json); "
                                                "default: register on the run first")
      ->check(CLI::ExistingFile);
  replay_cmd->add_option("--angulation", replay_flags.angulation_track,
                         "A video's C-arm angulation track (JSON lines, README); without it the overlay is never live")
      ->check(CLI::ExistingFile);
  replay_cmd->add_option("--crop", replay_flags.crop, "X,Y,W,H: the part of a video's picture that is the X-ray image");
  replay_cmd->add_option("--pixel-spacing", replay_flags.pixel_spacing_mm,
                         "A video's detector pixel spacing in mm: one value, or between columns and between rows "
                         "(default: the configured [detector]'s)")
      ->expected(1, 2);
  replay_cmd->add_option("--volume", replay_flags.volume_path, "Volume for the 3D layer (default: CPU centerlines)")
      ->check(CLI::ExistingFile);
  replay_cmd->add_option("--config", replay_flags.config_path, "TOML file over the embedded default")
      ->check(CLI::ExistingFile);
  replay_cmd->add_option("--frames", replay_flags.frames, "Output frames (0: the run once; more loops it)");
  replay_cmd->add_option("--pacing", replay_flags.pacing, "realtime (recorded frame times) or step")
      ->check(CLI::IsMember({"realtime", "step"}));
  replay_cmd->add_option("--record", replay_flags.record_dir, "Write frames, frames.jsonl and summary.json here");
  replay_cmd->add_option("--record-raw", replay_flags.raw_record_dir, "Keep every input here (as carmd run --record-raw)");
  replay_cmd->add_flag("--overwrite", replay_flags.overwrite, "Replace an existing recording");
  addSetOption(replay_cmd, replay_flags.sets);

  // carmd hid describe
  std::string hid_path;
  bool hid_json = false;
  auto* hid_cmd = addGroup(app, "hid", "HID mirror controllers");
  auto* hid_describe_cmd =
      hid_cmd->add_subcommand("describe", "Parsed controls of a HID report descriptor (.bin, hid-recorder file or /dev/hidrawN)");
  hid_describe_cmd->add_option("source", hid_path, "Descriptor bytes, hid-recorder file (its R: line) or hidraw node")
      ->required();
  hid_describe_cmd->add_flag("--json", hid_json, "JSON (default: text)");

  // carmd geometry
  GeometryFlags geo;
  auto* geo_cmd = app.add_subcommand("geometry", "Print the C-arm view (source, detector frame, P) for an angulation");
  geo_cmd->add_option("--config", geo.config_path, "TOML file over the embedded default")->check(CLI::ExistingFile);
  geo_cmd->add_option("--primary", geo.primary_deg, "Primary angle, LAO + / RAO -");
  geo_cmd->add_option("--secondary", geo.secondary_deg, "Secondary angle, CRAN + / CAUD -");
  geo_cmd->add_option("--sid", geo.sid_mm, "Source to image distance, mm");
  geo_cmd->add_option("--sod", geo.sod_mm, "Source to isocentre distance, mm");

  // carmd sim export
  ExportFlags exp;
  auto* sim_cmd = addGroup(app, "sim", "Simulator tools");
  auto* export_cmd = sim_cmd->add_subcommand("export", "Write the phantom: volume (.mha), centerlines and ground truth");
  export_cmd->add_option("--dir", exp.dir, "Output directory")->required();
  export_cmd->add_option("--config", exp.config_path, "TOML file over the embedded default")->check(CLI::ExistingFile);
  export_cmd->add_option("--seed", exp.seed, "Phantom seed (sim.seed)");

  // carmd sim angulation
  std::optional<std::string> feed_udp, feed_serial, feed_config, feed_key;
  int feed_baud = 115200;
  double feed_rate = 50.0, feed_seconds = 0.0;
  auto* feed_cmd = sim_cmd->add_subcommand(
      "angulation", "Play the C-arm interface: the configured trajectory as protocol frames (serial or UDP)");
  feed_cmd->add_option("--udp", feed_udp, "HOST:PORT to send datagrams to");
  feed_cmd->add_option("--serial", feed_serial, "Serial device (tty) to write frames to");
  feed_cmd->add_option("--baud", feed_baud, "Serial baud rate");
  feed_cmd->add_option("--rate", feed_rate, "Samples per second")->check(CLI::Range(1.0, 1000.0));
  feed_cmd->add_option("--seconds", feed_seconds, "Stop after this long (0: until interrupted)");
  feed_cmd->add_option("--key-file", feed_key,
                       "Authenticate every frame (HMAC-SHA256) with the hex key in this 0600 file, as input.udp.key_file");
  feed_cmd->add_option("--config", feed_config, "TOML file over the embedded default (carm, carm.move)")
      ->check(CLI::ExistingFile);

  // carmd pacs (send, store, fetch, listen, queue, echo)
  PacsCli pacs_cli;
  addPacsCommands(app, pacs_cli);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int rc = app.exit(e);
    return rc == 0 ? 0 : 2;
  }
  // Under systemd with stderr on the journal: journald entries with priorities
  // and fields (daemon/journal.hpp); otherwise coloured lines on stderr.
  if (stderrIsJournal()) {
    spdlog::set_default_logger(std::make_shared<spdlog::logger>("carmd", makeJournalSink()));
  } else {
    spdlog::set_default_logger(spdlog::stderr_color_mt("carmd"));
  }
  spdlog::set_level(spdlog::level::from_str(log_level));
  // Long work shows a bar (terminal) or JSON lines on stderr, at the info level.
  if (spdlog::get_level() <= spdlog::level::info) installProgressPrinter();

  try {
    if (*run_cmd) {
      installSignalHandlers();
      return commandRun(run, g_stop);
    }
    if (*config_cmd) return commandConfig(check_path);
    if (*bench_frame) return benchFramePath(bench);
    if (*bench_render_cmd) return benchRender(bench_render);
    if (*bench_reg_cmd) {
      const nlohmann::json report = benchRegister(bench_reg);
      if (!bench_reg_json) std::cout << benchRegisterTable(report) << "\n";
      std::cout << report.dump(2) << "\n";
      return 0;
    }
    if (*bench_instr_cmd) {
      std::cout << benchInstrument(bench_instr).dump(2) << "\n";
      return 0;
    }
    if (*soak_cmd) {
      soak_options.carmd = std::filesystem::read_symlink("/proc/self/exe").string();
      const nlohmann::json report = soak::runSoak(soak_options);
      if (!soak_json)
        std::cout << fmt::format("soak: {} after {:.1f} min, {} faults, {} crashes, worst recovery {:.0f} ms{}\n",
                                 report["pass"].get<bool>() ? "PASS" : "FAIL", soak_options.minutes,
                                 report["faults"]["faults"].get<std::size_t>(), report["crashes"].get<std::size_t>(),
                                 report["faults"]["recovery_ms_max"].get<double>(),
                                 report["failed"].empty() ? "" : " (" + report["failed"].dump() + ")");
      std::cout << report.dump(2) << "\n";
      return report["pass"].get<bool>() ? 0 : 1;
    }
    if (*devices_cmd) return commandDevices(devices_json);
    if (*render_cmd) return commandRender(render);
    if (*xa_info_cmd) return commandXaInfo(xa_path, xa_frames_only);
    if (*xa_video_cmd) return commandXaToVideo(xa_path, xa_video_out, xa_track_out);
    if (*geo_cmd) return commandGeometry(geo);
    if (*replay_cmd) {
      installSignalHandlers();
      return commandReplay(replay_flags, replay_files, replay_pose, g_stop);
    }
    if (*hid_describe_cmd) {
      const nlohmann::json d = drivers::describeHid(hid_path);
      std::cout << (hid_json ? d.dump(2) + "\n" : drivers::renderHidDescription(d));
      return 0;
    }
    if (*reg_cmd) {
      const nlohmann::json report = registerXa(reg);
      std::cout << (reg_json ? report.dump(2) + "\n" : registerReportText(report));
      return report["status"] == "failed" ? 1 : 0;
    }
    if (*export_cmd) return commandSimExport(exp);
    if (pacs_cli.selected()) {
      installSignalHandlers();
      return runPacsCommand(pacs_cli, g_stop);
    }
    if (*feed_cmd) {
      installSignalHandlers();
      return commandSimAngulation(feed_udp, feed_serial, feed_baud, feed_rate, feed_seconds, feed_config, feed_key, g_stop);
    }
  } catch (const InputError& e) {
    std::cerr << "carmd: " << e.domain() << (*e.domain() ? ": " : "") << e.what() << "\n";
    return 2;
  } catch (const RuntimeFailure& e) {
    std::cerr << "carmd: " << e.domain() << ": " << e.what() << "\n";
    return 1;
  } catch (const std::exception& e) {
    std::cerr << "carmd: error: " << e.what() << "\n";
    return 1;
  }
  return 2;
}
