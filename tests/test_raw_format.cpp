// The black-box recording's line formats (daemon/raw_format.hpp): golden lines, exact
// round trips of random values, errors naming the file, line and key, and JSON-lines
// files cut short by a crash.
#include "daemon/raw_format.hpp"

#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>

#include "tests/temp_dir.hpp"

namespace carmd {
namespace {

TEST(RawFormat, LinesAreTheDocumentedGoldenText) {
  EXPECT_EQ(rawLine(RawFrameLine{5, 1234567890123, true}).dump(), R"({"corrupt":true,"seq":5,"t_ns":1234567890123})");
  Timed<Angulation> s;
  s.t_ns = 42;
  s.value.primary_deg = -30.5;
  s.value.secondary_deg = 12.25;
  s.value.sid_mm = 1195;
  s.value.sod_mm = 785;
  s.value.table_mm = {0, 12.5, -1};
  s.value.moving = true;
  EXPECT_EQ(rawLine(s).dump(),
            R"({"moving":true,"primary_deg":-30.5,"secondary_deg":12.25,"sid_mm":1195.0,"sod_mm":785.0,"t_ns":42,)"
            R"("table_mm":[0.0,12.5,-1.0]})");
  EXPECT_EQ(rawLine(MirrorInput{7, MirrorAction::Tilt, 5, -2.5}).dump(),
            R"({"a":5.0,"action":"tilt","b":-2.5,"t_ns":7})");
  RecordedControl c;
  c.plane = "B";
  c.seq = 9;
  c.settings = {{"overlay.encoding", "\"GRAY\""}};
  c.mirror = {MirrorInput{8, MirrorAction::SnapAlign, 0, 0}};
  c.soi_mm = Eigen::Vector3d(1, 2, 3);
  EXPECT_EQ(rawLine(c).dump(),
            R"({"mirror":[{"a":0.0,"action":"snap_align","b":0.0,"t_ns":8}],"plane":"B","seq":9,)"
            R"("settings":[["overlay.encoding","\"GRAY\""]],"soi_mm":[1.0,2.0,3.0]})");
  RecordedControl events;  // a frame before which only input events were applied
  events.seq = 10;
  events.inputs = 3;
  EXPECT_EQ(rawLine(events).dump(), R"({"inputs":3,"plane":"A","seq":10})");
  const RecordedControl back = rawControlLine(nlohmann::json::parse(rawLine(events).dump()), "test");
  EXPECT_EQ(back.inputs, 3u);
  EXPECT_EQ(back.seq, 10u);
  EXPECT_TRUE(back.settings.empty() && back.mirror.empty() && !back.soi_mm);
}

// Doubles go out with all their digits: what is read back is what was recorded.
TEST(RawFormat, RandomValuesRoundTripExactly) {
  std::mt19937_64 rng(13);
  std::uniform_real_distribution<double> u(-1000, 1000);
  for (int i = 0; i < 500; ++i) {
    Timed<Angulation> s;
    s.t_ns = static_cast<TimeNs>(rng() >> 2);
    s.value.primary_deg = u(rng) / 6;
    s.value.secondary_deg = u(rng) / 12;
    s.value.sid_mm = 1000 + u(rng) / 3;
    s.value.sod_mm = 700 + u(rng) / 5;
    s.value.table_mm = {u(rng), u(rng), u(rng)};
    s.value.moving = rng() & 1;
    const Timed<Angulation> b = rawAngulationLine(nlohmann::json::parse(rawLine(s).dump()), "test");
    ASSERT_EQ(b.t_ns, s.t_ns);
    ASSERT_EQ(b.value.primary_deg, s.value.primary_deg);
    ASSERT_EQ(b.value.secondary_deg, s.value.secondary_deg);
    ASSERT_EQ(b.value.sid_mm, s.value.sid_mm);
    ASSERT_EQ(b.value.sod_mm, s.value.sod_mm);
    ASSERT_EQ(b.value.table_mm, s.value.table_mm);
    ASSERT_EQ(b.value.moving, s.value.moving);
    const MirrorInput e{static_cast<TimeNs>(rng() >> 2), static_cast<MirrorAction>(rng() % 7), u(rng), u(rng)};
    const MirrorInput f = rawInputLine(nlohmann::json::parse(rawLine(e).dump()), "test");
    ASSERT_EQ(f.t_ns, e.t_ns);
    ASSERT_EQ(f.action, e.action);
    ASSERT_EQ(f.a, e.a);
    ASSERT_EQ(f.b, e.b);
  }
}

std::string errorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const RawRecordingError& e) {
    return e.what();
  }
  return {};
}

TEST(RawFormat, ABadLineNamesItsPlaceAndKey) {
  const auto no_sid = nlohmann::json::parse(R"({"t_ns":1,"primary_deg":0,"secondary_deg":0,"sod_mm":700,)"
                                            R"("table_mm":[0,0,0],"moving":false})");
  EXPECT_NE(errorOf([&] { rawAngulationLine(no_sid, "x/angulation-A.jsonl:3"); }).find("x/angulation-A.jsonl:3: no \"sid_mm\""),
            std::string::npos);
  EXPECT_NE(errorOf([&] { rawInputLine(nlohmann::json::parse(R"({"t_ns":1,"action":"spin","a":0,"b":0})"), "i:1"); })
                .find("spin is not a mirror action"),
            std::string::npos);
  EXPECT_NE(errorOf([&] { rawFrameLine(nlohmann::json::parse(R"({"seq":"one","t_ns":1,"corrupt":false})"), "f:2"); })
                .find("f:2: \"seq\" has the wrong type"),
            std::string::npos);
  EXPECT_NE(errorOf([&] { rawControlLine(nlohmann::json::parse(R"({"plane":"C","seq":1})"), "c:1"); }).find("plane"),
            std::string::npos);
}

TEST(RawFormat, AFileCutShortByACrashEndsBeforeItsLastLine) {
  test::TempDir tmp("carmd_raw_");
  const std::string path = tmp.path("lines.jsonl");
  std::ofstream(path) << "{\"a\":1}\n{\"a\":2}\n{\"a\":3";  // the third line's writer died
  EXPECT_EQ(readJsonLines(path).size(), 2u);
  std::ofstream(path, std::ios::trunc) << "{\"a\":1}\n{\"a\":2}\n{\"a\":3}";  // whole JSON, but no newline: not finished
  EXPECT_EQ(readJsonLines(path).size(), 2u);
  std::ofstream(path, std::ios::trunc) << "{\"a\":1}\n{\"a\n{\"a\":3}\n";
  EXPECT_NE(errorOf([&] { readJsonLines(path); }).find("lines.jsonl:2: not JSON"), std::string::npos);
  EXPECT_NE(errorOf([&] { readJsonLines(tmp.path("none.jsonl")); }).find("cannot be read"), std::string::npos);
}

}  // namespace
}  // namespace carmd
