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
#include "drivers/angulation_track.hpp"
#include "drivers/video_file.hpp"
#include "drivers/xa_run.hpp"
#include "registration/vessel_model_io.hpp"
#include "registration/vtk_centerlines.hpp"
#include "render/cpu_overlay.hpp"
#include "render/gl_raycaster.hpp"
#include "drivers/volume_io.hpp"
#include <opencv2/imgcodecs.hpp>
#include "sim/phantom.hpp"
#include "sim/scenario.hpp"
#include "sim/sources.hpp"
#include "daemon/http_server.hpp"
#include "daemon/igtl_server.hpp"
#include "daemon/live.hpp"
#include "daemon/pacs_command.hpp"
#include "daemon/raw_replay.hpp"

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

}  // namespace

// The surfaces of a run: its Live state and, when [http] and [igtl] are on, the
// servers that show it; made before the long start-up work, so that work is seen too.
struct Surfaces {
  explicit Surfaces(const Config& config) : live(config) {
    if (config.http.enabled) http.emplace(config.http, live);
    if (config.igtl.enabled) igtl.emplace(config.igtl, live);
  }
  Live live;
  std::optional<HttpServer> http;  // declared after `live`: stopped before it goes
  std::optional<IgtlServer> igtl;
};

int commandRun(const RunFlags& flags, const std::atomic<bool>& stop) {
  RunOptions options;
  options.config = loadConfig(flags.config_path, overridesFrom(flags));
  options.record_dir = flags.record_dir;
  options.overwrite = flags.overwrite;
  options.raw_record_dir = flags.raw_record_dir;
  Surfaces surfaces(options.config);
  options.live = &surfaces.live;
  options.model_path = flags.model_path;
  options.volume_path = flags.volume_path;
  if (flags.model_path) options.model = loadVesselModel(*flags.model_path);
  if (flags.volume_path) options.volume = readVolume(*flags.volume_path, options.config.limits);
  PacsAutoSend pacs(options.config.pacs);  // [pacs]: the finished recording goes to the PACS
  const int rc = flags.sim ? runSimulated(options, stop) : runDevices(options, stop);
  if (rc == 0 && options.record_dir) pacs.recordingFinished(*options.record_dir);
  return rc;
}

namespace {

// The file a raw recording refers to: the recorded path, or `given` in its place (the
// file moved), each checked against the recorded SHA-256.
std::optional<std::string> recordedFile(const RawReference& ref, const std::optional<std::string>& given,
                                        const std::string& what) {
  if (!ref.path) {
    if (given) throw UsageError("replay: the recording's " + what + " is the simulator's: no --" + what);
    return std::nullopt;
  }
  RawReference where = ref;
  if (given) where.path = *given;
  return checkedReference(where, "replay: the " + what);
}

// The recorded configuration for a replay on this machine: what it processed with, but
// not where it listened, what it drove or sent (the suite's outputs, its PACS, its
// ports: this machine's defaults), then the command line's keys over it.
Config replayedConfig(const std::string& path, const std::vector<std::pair<std::string, std::string>>& overrides) {
  Config c = loadConfig(path);
  const Config here;
  for (const ConfigKey& k : configKeys())
    for (const char* prefix : {"input.", "output.", "biplane.input.", "biplane.output.", "http.", "igtl.", "pacs.",
                               "sim.devices.", "record.raw"})
      if (k.key.starts_with(prefix)) setConfigValue(c, k.key, configValue(here, k.key), "replay");
  for (const auto& [key, value] : overrides) setConfigValue(c, key, value, "command line");
  resolveConfig(c);
  return c;
}

}  // namespace

// carmd replay DIR: a black-box recording with its own configuration (the command
// line's --set, --frames and --pacing over it), model, volume and pose.
int replayRaw(const RunFlags& flags, const std::string& dir, const std::optional<std::string>& pose_path,
              const std::atomic<bool>& stop) {
  if (flags.config_path) throw UsageError("replay: " + dir + " holds its own configuration (config.toml): use --set");
  if (pose_path) throw UsageError("replay: " + dir + " holds its own stored pose: no --pose");
  if (flags.angulation_track || flags.crop || !flags.pixel_spacing_mm.empty())
    throw UsageError("replay: --angulation, --crop and --pixel-spacing are for video files; a raw recording has its own");
  auto rec = std::make_shared<RawRecording>(readRawRecording(dir));
  if (!rec->complete)
    spdlog::warn("replay {}: the recording did not end cleanly (no end.json): it plays up to its last whole frame", dir);
  ReplayOptions replay;
  replay.raw = rec;
  replay.run.config = replayedConfig(rec->config_path.string(), overridesFrom(flags));
  replay.run.record_dir = flags.record_dir;
  replay.run.overwrite = flags.overwrite;
  if (!flags.frames) replay.run.config.run.frames = 0;  // the whole recording
  replay.run.raw_record_dir = flags.raw_record_dir;
  replay.run.model_path = recordedFile(rec->model, flags.model_path, "model");
  replay.run.volume_path = recordedFile(rec->volume, flags.volume_path, "volume");
  if (replay.run.model_path) replay.model = loadVesselModel(*replay.run.model_path);
  if (replay.run.volume_path) replay.run.volume = readVolume(*replay.run.volume_path, replay.run.config.limits);
  Surfaces surfaces(replay.run.config);
  replay.run.live = &surfaces.live;
  PacsAutoSend pacs(replay.run.config.pacs);
  const int rc = runReplay(replay, stop);
  if (rc == 0 && replay.run.record_dir) pacs.recordingFinished(*replay.run.record_dir);
  return rc;
}

int commandReplay(const RunFlags& flags, const std::vector<std::string>& dicom_paths,
                  const std::optional<std::string>& pose_path,
                  const std::atomic<bool>& stop) {
  ReplayOptions replay;
  if (dicom_paths.size() == 1 && isRawRecording(dicom_paths[0])) return replayRaw(flags, dicom_paths[0], pose_path, stop);
  if (!flags.model_path) throw UsageError("replay: --model is needed (only a raw recording names its own)");
  replay.run.config = loadConfig(flags.config_path, overridesFrom(flags));
  replay.run.record_dir = flags.record_dir;
  replay.run.overwrite = flags.overwrite;
  replay.run.raw_record_dir = flags.raw_record_dir;
  replay.run.model_path = flags.model_path;
  replay.run.volume_path = flags.volume_path;
  Surfaces surfaces(replay.run.config);
  replay.run.live = &surfaces.live;
  const bool video = std::any_of(dicom_paths.begin(), dicom_paths.end(), drivers::isVideoFileName);
  if (video) {
    if (dicom_paths.size() != 1) throw UsageError("replay: one video file at a time (biplane video is not read)");
    if (!pose_path)
      throw UsageError("replay: " + dicom_paths[0] + " is a video: give the model's pose with --pose (e.g. from " +
                       "carmd register --json on a DICOM run of the same session); carmd does not register on video");
    VideoReplayOptions v;
    v.path = dicom_paths[0];
    v.track_path = flags.angulation_track;
    if (flags.crop) v.crop = drivers::parseVideoCrop(*flags.crop, "--crop");
    for (double mm : flags.pixel_spacing_mm)
      if (!(mm >= 1e-3 && mm <= 10)) throw UsageError("replay: --pixel-spacing " + std::to_string(mm) + " mm is outside 0.001..10");
    if (flags.pixel_spacing_mm.size() == 1) v.pixel_spacing_mm = std::array{flags.pixel_spacing_mm[0], flags.pixel_spacing_mm[0]};
    if (flags.pixel_spacing_mm.size() == 2) v.pixel_spacing_mm = std::array{flags.pixel_spacing_mm[0], flags.pixel_spacing_mm[1]};
    replay.video = v;
  } else if (flags.angulation_track || flags.crop || !flags.pixel_spacing_mm.empty()) {
    throw UsageError("replay: --angulation, --crop and --pixel-spacing are for video files; a DICOM run has its own");
  }
  replay.dicom_paths = dicom_paths;
  replay.model = loadVesselModel(*flags.model_path);
  if (flags.volume_path) replay.run.volume = readVolume(*flags.volume_path, replay.run.config.limits);
  if (pose_path) {
    const PoseFile file = readPoseFile(*pose_path);
    replay.pose = file.pose;
    replay.table_reference = file.table_reference;
    replay.pose_source = *pose_path;
  } else {
    // No pose: register on the run (both planes' runs, jointly) first, as `carmd register` would.
    RegisterOptions reg;
    reg.model_path = *flags.model_path;
    reg.dicom_paths = dicom_paths;
    const nlohmann::json report = registerXa(reg);
    std::string runs;
    for (const std::string& p : dicom_paths) runs += (runs.empty() ? "" : " and ") + p;
    if (report["status"] == "failed")
      throw UsageError("replay: registering the model on " + runs + " failed (" +
                       report["reason"].get<std::string>() + "); give a start pose with --pose");
    for (int r = 0; r < 4; ++r)
      for (int c = 0; c < 4; ++c) replay.pose(r, c) = report["pose"][r][c].get<double>();
    replay.pose_source = "registered on the run (" + report["start"].get<std::string>() + ", " +
                         report["status"].get<std::string>() + ")";
    spdlog::info("start pose: {}", replay.pose_source);
  }
  PacsAutoSend pacs(replay.run.config.pacs);
  const int rc = runReplay(replay, stop);
  if (rc == 0 && replay.run.record_dir) pacs.recordingFinished(*replay.run.record_dir);
  return rc;
}

int commandSimAngulation(const std::optional<std::string>& udp, const std::optional<std::string>& serial, int baud,
                         double rate_hz, double seconds, const std::optional<std::string>& config_path,
                         const std::optional<std::string>& key_file, const std::atomic<bool>& stop) {
  if (udp.has_value() == serial.has_value()) throw UsageError("sim angulation: give exactly one of --udp or --serial");
  const Config config = loadConfig(config_path);
  const sim::AngulationTrajectory trajectory = config.move.from(config.angulation);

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
  if (key_file) {
    try {
      sender->authenticate(drivers::loadAngulationKey(*key_file, "--key-file"));
    } catch (const std::runtime_error& e) {
      throw UsageError(std::string("sim angulation: ") + e.what());
    }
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

int commandRender(const RenderFlags& f) {
  RunFlags as_run;
  as_run.sets = f.sets;
  as_run.primary_deg = f.primary_deg;
  as_run.secondary_deg = f.secondary_deg;
  Config config = loadConfig(f.config_path, overridesFrom(as_run));
  const Volume volume = readVolume(f.volume_path, config.limits);
  const auto window = valueWindow(volume, config.overlay.value_min, config.overlay.value_max);
  if (!f.soi.empty() && f.soi.size() != 3) throw UsageError("render: --soi takes three numbers (x y z, LPS mm)");
  const Eigen::Vector3d soi = f.soi.empty() ? volumeCenter(volume) : Eigen::Vector3d(f.soi[0], f.soi[1], f.soi[2]);
  // The volume's centre at the isocentre, as the C-arm would be set up for it.
  config.angulation.table_mm = -volumeCenter(volume);
  config.detector = Detector::centered(f.size, f.size, 0.3 * 512.0 / f.size);
  const CarmView view = makeCarmView(config.angulation, config.detector);

  const MirrorState& ms = config.mirror;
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

int commandXaToVideo(const std::string& path, const std::string& video_path,
                     const std::optional<std::string>& track_path) {
  const drivers::XaRun run = track_path ? drivers::readXaRun(path) : drivers::readXaFramesOnly(path);
  const GreyImage& first = run.frames.front();
  drivers::VideoWriter writer(video_path, first.width, first.height, first.bits);
  std::vector<drivers::TrackSample> track;
  for (std::size_t i = 0; i < run.frames.size(); ++i) {
    // Matroska keeps milliseconds: the track's sample sits at its frame's stored time,
    // so the frame finds it as the sample valid at its capture.
    const TimeNs t = (run.frame_offsets_ns[i] + kNsPerMs / 2) / kNsPerMs * kNsPerMs;
    writer.write(run.frames[i], t);
    if (track_path) {
      drivers::TrackSample s{t, run.angulation[i]};
      s.angulation.table_mm = Eigen::Vector3d::Zero();  // the run's own table position is the pose's reference
      track.push_back(s);
    }
  }
  writer.close();
  if (track_path) drivers::writeAngulationTrack(*track_path, track);
  const json out = {{"video", video_path},
                    {"track", track_path ? json(*track_path) : json(nullptr)},
                    {"frames", run.frames.size()},
                    {"width", first.width},
                    {"height", first.height},
                    {"bits", first.bits},
                    {"pixel_spacing_mm", {run.detector.spacing_col_mm, run.detector.spacing_row_mm}}};
  std::cout << out.dump(2) << "\n";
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
                    {"image_plane", run.image_plane},
                    {"acquisition_start_s", run.acquisition_start_s ? json(*run.acquisition_start_s) : json(nullptr)},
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
  const sim::Scenario world = sim::buildScenario(c.sim, -c.angulation.table_mm);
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
  json truth = {{"seed", c.sim.phantom.seed}, {"aneurysms", json::array()}};
  for (const auto& a : world.phantom.aneurysms)
    truth["aneurysms"].push_back({{"center_mm", vec(a.center)}, {"radius_mm", a.radius_mm}, {"node", a.node}});
  // The way the simulated catheter (sim.catheter) goes: entry to the aneurysm's vessel.
  if (!world.phantom.aneurysms.empty() && world.phantom.aneurysms[0].node >= 0) {
    json path = json::array();
    const sim::CatheterPath way = sim::CatheterPath::toNode(world.phantom, world.phantom.aneurysms[0].node);
    for (const auto& p : way.points()) path.push_back(vec(p));
    truth["catheter_path_mm"] = path;
  }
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
