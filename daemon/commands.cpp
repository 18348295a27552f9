#include "daemon/commands.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <stop_token>
#include <thread>
#include <iostream>
#include <nlohmann/json.hpp>

#include "daemon/compositor.hpp"
#include "daemon/config.hpp"
#include "daemon/pipeline.hpp"
#include "daemon/register.hpp"
#include "drivers/angulation_sender.hpp"
#include "drivers/device_inventory.hpp"
#include "drivers/xa_run.hpp"
#include "registration/vessel_model_io.hpp"
#include "registration/vtk_centerlines.hpp"
#include "render/cpu_overlay.hpp"
#include "render/layer_renderer.hpp"
#include "render/gl_raycaster.hpp"
#include "render/volume_io.hpp"
#include <opencv2/imgcodecs.hpp>
#include "sim/phantom.hpp"
#include "sim/scenario.hpp"
#include "sim/sources.hpp"

namespace carmd {
namespace {

using nlohmann::json;

json vec(const Eigen::Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); }

std::string quoted(const std::string& s) { return "\"" + s + "\""; }

// A TOML literal for a number, exact (std::to_string would keep 6 decimals).
std::string literal(double v) {
  std::ostringstream os;
  os << std::setprecision(17) << v;
  std::string s = os.str();
  if (s.find_first_of(".eEn") == std::string::npos) s += ".0";  // keep it a float; nan/inf stay words
  return s;
}

std::vector<std::pair<std::string, std::string>> overridesFrom(const RunFlags& f) {
  std::vector<std::pair<std::string, std::string>> o;
  for (const auto& s : f.sets) {
    const auto eq = s.find('=');
    if (eq == std::string::npos || eq == 0) throw UsageError("--set " + s + ": expected section.key=value");
    o.emplace_back(s.substr(0, eq), s.substr(eq + 1));
  }
  if (f.frames) o.emplace_back("run.frames", std::to_string(*f.frames));
  if (f.pacing) o.emplace_back("run.pacing", quoted(*f.pacing));
  if (f.encoding) o.emplace_back("overlay.encoding", quoted(*f.encoding));
  if (f.seed) o.emplace_back("sim.seed", std::to_string(*f.seed));
  if (f.primary_deg) o.emplace_back("carm.primary_deg", literal(*f.primary_deg));
  if (f.secondary_deg) o.emplace_back("carm.secondary_deg", literal(*f.secondary_deg));
  return o;
}

struct Stats {
  double median, p95, p99;
};

Stats stats(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  auto at = [&](double q) { return v[static_cast<size_t>(q * static_cast<double>(v.size() - 1))]; };
  return {at(0.5), at(0.95), at(0.99)};
}

json statsJson(const Stats& s) { return {{"median_ms", s.median}, {"p95_ms", s.p95}, {"p99_ms", s.p99}}; }

}  // namespace

int commandRun(const RunFlags& flags, const std::atomic<bool>& stop) {
  RunOptions options{loadConfig(flags.config_path, overridesFrom(flags)), flags.record_dir, flags.overwrite, {}, {}};
  if (flags.model_path) options.model = loadVesselModel(*flags.model_path);
  if (flags.volume_path) options.volume = readVolume(*flags.volume_path);
  return flags.sim ? runSimulated(options, stop) : runDevices(options, stop);
}

int commandReplay(const RunFlags& flags, const std::string& dicom_path, const std::optional<std::string>& pose_path,
                  const std::atomic<bool>& stop) {
  ReplayOptions replay;
  replay.run = RunOptions{loadConfig(flags.config_path, overridesFrom(flags)), flags.record_dir, flags.overwrite, {}, {}};
  replay.dicom_path = dicom_path;
  replay.model = loadVesselModel(*flags.model_path);
  if (flags.volume_path) replay.run.volume = readVolume(*flags.volume_path);
  if (pose_path) {
    const PoseFile file = readPoseFile(*pose_path);
    replay.pose = file.pose;
    replay.table_reference = file.table_reference;
    replay.pose_source = *pose_path;
  } else {
    // No pose: register on the run itself first, as `carmd register` would.
    RegisterOptions reg;
    reg.model_path = *flags.model_path;
    reg.dicom_paths = {dicom_path};
    const nlohmann::json report = registerXa(reg);
    if (report["status"] == "failed")
      throw UsageError("replay: registering the model on " + dicom_path + " failed (" +
                       report["reason"].get<std::string>() + "); give a start pose with --pose");
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) replay.pose(r, c) = report["pose"][r][c].get<double>();
    replay.pose_source = "registered on the run (" + report["start"].get<std::string>() + ", " +
                         report["status"].get<std::string>() + ")";
    spdlog::info("start pose: {}", replay.pose_source);
  }
  return runReplay(replay, stop);
}

int commandSimAngulation(const std::optional<std::string>& udp, const std::optional<std::string>& serial, int baud,
                         double rate_hz, double seconds, const std::optional<std::string>& config_path,
                         const std::atomic<bool>& stop) {
  if (udp.has_value() == serial.has_value()) throw UsageError("sim angulation: give exactly one of --udp or --serial");
  const Config config = loadConfig(config_path);
  sim::AngulationTrajectory trajectory;
  trajectory.from = trajectory.to = config.angulation;
  trajectory.to.primary_deg = config.move.primary_deg;
  trajectory.to.secondary_deg = config.move.secondary_deg;
  trajectory.moves = config.move.enabled;
  trajectory.start_s = config.move.start_s;
  trajectory.duration_s = config.move.duration_s;

  std::unique_ptr<drivers::AngulationSender> sender;
  if (udp) {
    const auto colon = udp->rfind(':');
    if (colon == std::string::npos) throw UsageError("sim angulation: --udp wants HOST:PORT, got " + *udp);
    int port = 0;
    try {
      port = std::stoi(udp->substr(colon + 1));
    } catch (const std::exception&) {
      throw UsageError("sim angulation: --udp port is not a number: " + *udp);
    }
    if (port < 1 || port > 65535) throw UsageError("sim angulation: --udp port out of range: " + *udp);
    sender = std::make_unique<drivers::UdpAngulationSender>(udp->substr(0, colon), static_cast<std::uint16_t>(port));
  } else {
    sender = drivers::FdAngulationSender::openSerial(*serial, baud);
  }
  drivers::TrajectoryStreamOptions stream;
  stream.rate_hz = rate_hz;
  stream.max_samples = seconds > 0 ? static_cast<std::uint64_t>(seconds * rate_hz) : 0;
  stream.heartbeat_interval_ns = kNsPerS;
  std::stop_source stopper;
  std::jthread watch([&](std::stop_token done) {  // SIGINT/SIGTERM ends the stream
    while (!done.stop_requested() && !stop) std::this_thread::sleep_for(std::chrono::milliseconds(20));
    stopper.request_stop();
  });
  const std::uint64_t sent = drivers::streamTrajectory(
      *sender, [&](TimeNs t) { return trajectory.at(static_cast<double>(t) / kNsPerS); }, stream,
      stopper.get_token());
  watch.request_stop();
  std::cerr << "carmd: sent " << sent << " angulation samples\n";
  return 0;
}

int commandConfig(const std::optional<std::string>& check_path) {
  if (!check_path) {
    std::cout << defaultConfigToml();
    return 0;
  }
  loadConfig(check_path);
  std::cout << *check_path << ": ok\n";
  return 0;
}

int commandBenchFramePath(const BenchFlags& flags) {
  Config config = loadConfig(std::nullopt);
  // Same field of view at any size: scale the pixel pitch.
  const double spacing = 0.3 * 512.0 / flags.size;
  config.detector = Detector::centered(flags.size, flags.size, spacing);
  const sim::Scenario world = sim::buildScenario(scenarioParams(config), Eigen::Vector3d::Zero());
  const Eigen::Vector3d soi = world.model.spots_of_interest.front();

  Frame frame;
  frame.image = world.fluoro->expose(makeCarmView(config.angulation, config.detector), 0);
  const std::optional<Timed<Angulation>> angulation = Timed<Angulation>{0, config.angulation};

  auto timeCompose = [&](bool mirror_on, LayerRenderer* renderer) {
    Config c = config;
    c.overlay.mirror = mirror_on;
    Compositor compositor(c, world.model, soi, world.model.spot_radii_mm.front(), renderer, false);
    if (renderer) {  // a first layer exists before timing, as in a running daemon
      compositor.compose(frame, angulation, {}, frame.t_capture_ns);
      renderer->waitFor(renderer->stats().requests, std::chrono::seconds(60));
    }
    std::vector<double> ms;
    for (int i = 0; i < flags.iterations + 10; ++i) {
      frame.sequence = static_cast<std::uint64_t>(i);
      const std::vector<MirrorInput> orbit = {{0, MirrorAction::Orbit, 1.0, 0.0}};
      const TimeNs t0 = monotonicNowNs();
      OutputFrame out = compositor.compose(frame, angulation, orbit, frame.t_capture_ns);
      const TimeNs t1 = monotonicNowNs();
      if (i >= 10) ms.push_back(static_cast<double>(t1 - t0) / kNsPerMs);  // 10 warm-up frames
    }
    return stats(ms);
  };
  // Baseline in the same process: the bare window/level conversion every frame needs.
  std::vector<double> base_ms;
  for (int i = 0; i < flags.iterations + 10; ++i) {
    cv::Mat bgr;
    const TimeNs t0 = monotonicNowNs();
    greyToBgr(frame.image, 0, 0, bgr);
    const TimeNs t1 = monotonicNowNs();
    if (i >= 10) base_ms.push_back(static_cast<double>(t1 - t0) / kNsPerMs);
  }
  const Stats base = stats(base_ms);
  const Stats with_mirror = timeCompose(true, nullptr);
  const Stats without_mirror = timeCompose(false, nullptr);
  // With the 3D layer: composite of the newest GL layer while the render thread
  // keeps re-rendering the orbiting mirror on the same cores.
  std::optional<Stats> with_layer;
  std::string layer_error;
  try {
    LayerRenderer renderer(world.volume, 0.0, 1.0, config.egl_device);
    with_layer = timeCompose(true, &renderer);
  } catch (const RenderError& e) {
    layer_error = e.what();
  }
  json out = {{"benchmark", "frame-path"},
              {"size", flags.size},
              {"iterations", flags.iterations},
              {"compose_mirror_on", statsJson(with_mirror)},
              {"compose_mirror_off", statsJson(without_mirror)},
              {"baseline_window_level", statsJson(base)},
              {"compose_gl_layer_mirror_on", with_layer ? statsJson(*with_layer) : json(layer_error)},
              {"ratio_median_mirror_on_vs_baseline", with_mirror.median / base.median}};
  std::cout << out.dump(2) << "\n";
  return 0;
}

int commandBenchRender(const BenchRenderFlags& flags) {
  const Config config = loadConfig(std::nullopt);
  auto context = EglContext::create(config.egl_device);
  GlRaycaster caster(*context);
  json cases = json::array();
  for (const int dim : flags.quick ? std::vector<int>{256} : std::vector<int>{256, 512}) {
    // The same phantom in a 128 mm cube: 0.5 mm voxels at 256^3, 0.25 mm at 512^3.
    sim::ScenarioParams params = scenarioParams(config);
    const sim::VesselPhantom phantom = sim::generatePhantom(params.phantom, Eigen::Vector3d::Zero());
    const Volume volume = sim::voxelize(phantom, 128.0 / dim, Eigen::Vector3d::Zero(), dim);
    size_t occupied = 0;
    for (float v : volume.data) occupied += v > 0.0f;
    caster.setVolume(volume, 0.0, 1.0);
    const Eigen::Vector3d soi = phantom.aneurysms.front().center;
    for (const int size : flags.quick ? std::vector<int>{512} : std::vector<int>{512, 1024}) {
      const CarmView view =
          makeCarmView(config.angulation, Detector::centered(size, size, 0.3 * 512.0 / size));
      MirrorState ms;
      ms.distance_mm = config.mirror.distance_mm;
      ms.half_size_mm = config.mirror.half_size_mm;
      ms.azimuth_deg = 60;
      const MirrorFrame mirror = MirrorController(ms).frame(view, soi);
      for (const bool mirror_on : {false, true}) {
        auto timeCase = [&](bool fast) {
          Scene scene{view, {}, {}};
          scene.settings.roi_center = soi;
          scene.settings.empty_space_skipping = fast;
          scene.settings.early_termination = fast;
          scene.mirror.enabled = mirror_on;
          scene.mirror.pose = mirror.pose;
          caster.render(scene);  // warm-up: shader variants, brick map
          std::vector<double> ms_list;
          for (int i = 0; i < flags.iterations; ++i) {
            const TimeNs t0 = monotonicNowNs();
            caster.render(scene);
            ms_list.push_back(static_cast<double>(monotonicNowNs() - t0) / kNsPerMs);
          }
          return stats(ms_list);
        };
        const Stats fast = timeCase(true);
        const std::optional<Stats> brute = flags.no_brute_force ? std::nullopt : std::optional(timeCase(false));
        cases.push_back({{"volume", dim},
                         {"occupied_fraction", static_cast<double>(occupied) / static_cast<double>(volume.data.size())},
                         {"image", size},
                         {"mirror", mirror_on},
                         {"layer", statsJson(fast)},
                         {"brute_force", brute ? statsJson(*brute) : json(nullptr)},
                         {"speedup_median", brute ? json(brute->median / fast.median) : json(nullptr)}});
        spdlog::info("{}^3 at {}^2, mirror {}: {:.1f} ms (brute force {:.1f} ms)", dim, size, mirror_on ? "on" : "off",
                     fast.median, brute ? brute->median : 0.0);
      }
    }
  }
  const json out = {{"benchmark", "render"},
                    {"gl_renderer", context->info().gl_renderer},
                    {"gl_version", context->info().gl_version},
                    {"egl_platform", context->info().platform},
                    {"iterations", flags.iterations},
                    {"cases", cases}};
  std::cout << out.dump(2) << "\n";
  return 0;
}

int commandRender(const RenderFlags& f) {
  RunFlags as_run;
  as_run.sets = f.sets;
  as_run.primary_deg = f.primary_deg;
  as_run.secondary_deg = f.secondary_deg;
  Config config = loadConfig(f.config_path, overridesFrom(as_run));
  const Volume volume = readVolume(f.volume_path);
  const auto window = valueWindow(volume, config.overlay.value_min, config.overlay.value_max);
  if (!f.soi.empty() && f.soi.size() != 3) throw UsageError("render: --soi takes three numbers (x y z, LPS mm)");
  const Eigen::Vector3d soi = f.soi.empty() ? volumeCenter(volume) : Eigen::Vector3d(f.soi[0], f.soi[1], f.soi[2]);
  // The volume's centre at the isocentre, as the C-arm would be set up for it.
  config.angulation.table_mm = -volumeCenter(volume);
  config.detector = Detector::centered(f.size, f.size, 0.3 * 512.0 / f.size);
  const CarmView view = makeCarmView(config.angulation, config.detector);

  const MirrorState ms = mirrorStateFrom(config);
  Scene scene = sceneFrom(config, view, ms, MirrorController(ms).frame(view, soi), soi);
  scene.mirror.enabled = scene.mirror.enabled && !f.no_mirror;

  auto context = EglContext::create(config.egl_device);
  GlRaycaster caster(*context);
  caster.setVolume(volume, window.first, window.second);
  const TimeNs t0 = monotonicNowNs();
  const Layer layer = caster.render(scene);
  const double ms_taken = static_cast<double>(monotonicNowNs() - t0) / kNsPerMs;

  cv::Mat bgr(layer.height, layer.width, CV_8UC3, cv::Scalar(40, 40, 40));
  compositeLayer(bgr, layer.rgba.data(), false);
  const std::filesystem::path out(f.out_path);
  const auto tmp = out.parent_path() / (out.stem().string() + ".tmp" + out.extension().string());
  if (!cv::imwrite(tmp.string(), bgr)) throw UsageError("render: " + f.out_path + ": cannot write the image");
  std::filesystem::rename(tmp, out);
  const json report = {{"volume", f.volume_path},
                       {"dims", {volume.dims.x(), volume.dims.y(), volume.dims.z()}},
                       {"spacing_mm", {volume.spacing.x(), volume.spacing.y(), volume.spacing.z()}},
                       {"value_window", {window.first, window.second}},
                       {"soi_mm", vec(soi)},
                       {"mirror", scene.mirror.enabled},
                       {"render_ms", ms_taken},
                       {"gl_renderer", context->info().gl_renderer},
                       {"out", f.out_path}};
  std::cout << report.dump(2) << "\n";
  return 0;
}

int commandXaInfo(const std::string& path, bool frames_only) {
  const drivers::XaRun run = frames_only ? drivers::readXaFramesOnly(path) : drivers::readXaRun(path);
  json frames = json::array();
  for (size_t i = 0; i < run.frames.size(); ++i) {
    json f = {{"index", i}, {"t_offset_ms", static_cast<double>(run.frame_offsets_ns[i]) / kNsPerMs}};
    if (run.hasGeometry()) {
      const Angulation& a = run.angulation[i];
      const CarmView view = makeCarmView(a, run.detector);
      f["angulation"] = {{"primary_deg", a.primary_deg}, {"secondary_deg", a.secondary_deg}, {"sid_mm", a.sid_mm},
                         {"sod_mm", a.sod_mm}, {"moving", a.moving}};
      f["source_mm"] = vec(view.source);
    }
    frames.push_back(f);
  }
  const GreyImage& first = run.frames.front();
  const json out = {{"path", run.path},
                    {"frames", run.frames.size()},
                    {"width", first.width},
                    {"height", first.height},
                    {"bits", first.bits},
                    {"pixel_spacing_mm", {run.detector.spacing_col_mm, run.detector.spacing_row_mm}},
                    {"spacing_source", run.spacing_source},
                    {"patient_position", run.patient_position},
                    {"ge_table", {{"present", run.ge_table.present}, {"vertical_mm", run.ge_table.vertical_mm},
                                  {"longitudinal_mm", run.ge_table.longitudinal_mm},
                                  {"lateral_mm", run.ge_table.lateral_mm}}},
                    {"notes", run.notes},
                    {"per_frame", frames}};
  std::cout << out.dump(2) << "\n";
  return 0;
}

int commandDevices(bool as_json) {
  const drivers::DeviceInventory inv = drivers::takeDeviceInventory();
  json j = {{"v4l2", json::array()}, {"hid", json::array()}, {"usb", json::array()}, {"problems", inv.problems}};
  for (const auto& d : inv.v4l2)
    j["v4l2"].push_back({{"path", d.path}, {"card", d.card}, {"driver", d.driver}, {"bus_info", d.bus_info},
                         {"capture", d.capture}, {"output", d.output}, {"streaming", d.streaming}});
  for (const auto& d : inv.hid)
    j["hid"].push_back({{"path", d.path}, {"vendor_id", d.vendor_id}, {"product_id", d.product_id},
                        {"usage_page", d.usage_page}, {"usage", d.usage}, {"interface", d.interface_number},
                        {"product", d.product}});
  for (const auto& d : inv.usb)
    j["usb"].push_back({{"bus", d.bus}, {"address", d.address}, {"vendor_id", d.vendor_id}, {"product_id", d.product_id}});
  if (as_json) {
    std::cout << j.dump(2) << "\n";
  } else {
    std::cout << "V4L2: " << inv.v4l2.size() << "  HID: " << inv.hid.size() << "  USB: " << inv.usb.size() << "\n";
    for (const auto& d : inv.v4l2) std::cout << "  " << d.path << "  " << d.card << " (" << d.driver << ")\n";
    for (const auto& d : inv.hid) std::cout << "  " << d.path << "  " << d.product << "\n";
    for (const auto& p : inv.problems) std::cout << "  ! " << p << "\n";
  }
  return 0;
}

int commandGeometry(const GeometryFlags& f) {
  Config c = loadConfig(f.config_path);
  if (f.primary_deg) c.angulation.primary_deg = *f.primary_deg;
  if (f.secondary_deg) c.angulation.secondary_deg = *f.secondary_deg;
  if (f.sid_mm) c.angulation.sid_mm = *f.sid_mm;
  if (f.sod_mm) c.angulation.sod_mm = *f.sod_mm;
  const CarmView v = makeCarmView(c.angulation, c.detector);
  json P = json::array();
  for (int r = 0; r < 3; ++r) P.push_back({v.P(r, 0), v.P(r, 1), v.P(r, 2), v.P(r, 3)});
  const json out = {{"primary_deg", c.angulation.primary_deg}, {"secondary_deg", c.angulation.secondary_deg},
                    {"sid_mm", c.angulation.sid_mm},           {"sod_mm", c.angulation.sod_mm},
                    {"isocenter_mm", vec(v.isocenter)},        {"source_mm", vec(v.source)},
                    {"detector_center_mm", vec(v.detector_center)}, {"beam", vec(v.beam)},
                    {"u", vec(v.u)},                           {"v", vec(v.v)},
                    {"P", P},                                  {"magnification", v.magnification()}};
  std::cout << out.dump(2) << "\n";
  return 0;
}

int commandSimExport(const ExportFlags& f) {
  std::vector<std::pair<std::string, std::string>> o;
  if (f.seed) o.emplace_back("sim.seed", std::to_string(*f.seed));
  const Config c = loadConfig(f.config_path, o);
  const sim::Scenario world = sim::buildScenario(scenarioParams(c), -c.angulation.table_mm);
  const std::filesystem::path dir(f.dir);
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec || !std::filesystem::is_directory(dir)) throw UsageError("sim export: " + dir.string() + ": cannot create directory");
  sim::writeMetaImage(world.volume, (dir / "phantom.mha").string());  // atomic: .tmp then rename

  json cl = {{"frame", "LPS mm"}, {"points", json::array()}, {"radii_mm", world.model.radii_mm},
             {"segments", json::array()}, {"spots_of_interest", json::array()},
             {"spot_radii_mm", world.model.spot_radii_mm}};
  for (const auto& p : world.model.points) cl["points"].push_back(vec(p));
  for (const auto& [a, b] : world.model.segments) cl["segments"].push_back({a, b});
  for (const auto& p : world.model.spots_of_interest) cl["spots_of_interest"].push_back(vec(p));
  json truth = {{"seed", c.sim.seed}, {"aneurysms", json::array()}};
  for (const auto& a : world.phantom.aneurysms)
    truth["aneurysms"].push_back({{"center_mm", vec(a.center)}, {"radius_mm", a.radius_mm}, {"node", a.node}});
  for (const auto& [name, doc] : {std::pair{"centerlines.json", cl}, std::pair{"truth.json", truth}}) {
    const auto tmp = dir / (std::string(name) + ".tmp");
    {
      std::ofstream out(tmp, std::ios::trunc);
      out << doc.dump(1) << "\n";
      if (!out.flush()) throw std::runtime_error(tmp.string() + ": write failed");
    }
    std::filesystem::rename(tmp, dir / name);
  }
  spdlog::info("wrote {}/phantom.mha, centerlines.json, truth.json", dir.string());
  return 0;
}

}  // namespace carmd
