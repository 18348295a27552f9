// Video files through FFmpeg (drivers/video_file) and angulation tracks
// (drivers/angulation_track): FFV1 written here reads back bit for bit at its depth
// with its times, crops, and bad files and tracks are refused naming file, line, key.
#include <gtest/gtest.h>
#include <unistd.h>

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavformat/avformat.h>
}

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "drivers/angulation_track.hpp"
#include "drivers/video_file.hpp"
#include "drivers/video_replay.hpp"
#include "tests/temp_dir.hpp"

namespace carmd::drivers {
namespace {

namespace fs = std::filesystem;

// Each test's own scratch folder.
struct TempDir : test::TempDir {
  TempDir() : test::TempDir("carmd_video_") {}
};

GreyImage randomImage(std::mt19937& rng, int w, int h, int bits) {
  GreyImage img(w, h, bits);
  std::uniform_int_distribution<int> value(0, (1 << bits) - 1);
  for (auto& p : img.pixels) p = static_cast<std::uint16_t>(value(rng));
  return img;
}

std::string errorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const InputError& e) {
    return e.what();
  }
  return {};
}

// Random sizes, depths and frame intervals: every pixel and every (millisecond) time
// comes back, the depth too (gray16le carries it as a tag).
TEST(VideoFile, Ffv1WrittenHereReadsBackBitForBitWithItsTimesAndDepth) {
  std::mt19937 rng(7);
  TempDir tmp;
  for (int bits : {8, 10, 12, 16}) {
    const int w = std::uniform_int_distribution<int>(16, 90)(rng), h = std::uniform_int_distribution<int>(16, 70)(rng);
    const std::string path = tmp.path("v" + std::to_string(bits) + ".mkv");
    std::vector<GreyImage> frames;
    std::vector<TimeNs> times;
    {
      VideoWriter writer(path, w, h, bits);
      TimeNs t = 0;
      for (int k = 0; k < 7; ++k) {
        frames.push_back(randomImage(rng, w, h, bits));
        times.push_back(t);
        writer.write(frames.back(), t);
        t += std::uniform_int_distribution<int>(5, 80)(rng) * kNsPerMs;  // variable frame rate
      }
      writer.close();
    }
    VideoReader reader(path);
    EXPECT_EQ(reader.info().codec, "ffv1");
    EXPECT_EQ(reader.info().bits, bits);
    EXPECT_EQ(reader.info().width, w);
    EXPECT_EQ(reader.info().height, h);
    EXPECT_EQ(reader.info().frame_offsets_ns, times);
    for (std::size_t k = 0; k < frames.size(); ++k) {
      auto d = reader.next();
      ASSERT_TRUE(d) << "frame " << k << " of " << path;
      EXPECT_EQ(d->offset_ns, times[k]);
      EXPECT_EQ(d->image.bits, bits);
      EXPECT_EQ(d->image.pixels, frames[k].pixels) << "frame " << k << ", " << bits << " bits";
    }
    EXPECT_FALSE(reader.next());
  }
}

// A YUV 4:2:0 video as a screen recorder or an H.264 capture holds it, written
// losslessly (FFV1) so the luma that goes in is known: its range says how it reads.
void writeYuvVideo(const std::string& path, const std::vector<std::vector<std::uint16_t>>& lumas, int w, int h,
                   AVColorRange range, AVPixelFormat format = AV_PIX_FMT_YUV420P) {
  const bool rgb = format == AV_PIX_FMT_BGR0;  // a screen recording's RGB: R = G = B = the value
  const bool wide = format == AV_PIX_FMT_YUV420P16LE;  // 16 bits, little-endian
  AVFormatContext* fmt = nullptr;
  ASSERT_GE(avformat_alloc_output_context2(&fmt, nullptr, "matroska", path.c_str()), 0);
  const AVCodec* codec = avcodec_find_encoder(AV_CODEC_ID_FFV1);
  AVStream* st = avformat_new_stream(fmt, nullptr);
  AVCodecContext* c = avcodec_alloc_context3(codec);
  c->width = w;
  c->height = h;
  c->pix_fmt = format;
  c->color_range = range;
  c->time_base = AVRational{1, 1000};
  ASSERT_GE(avcodec_open2(c, codec, nullptr), 0);
  avcodec_parameters_from_context(st->codecpar, c);
  st->time_base = c->time_base;
  ASSERT_GE(avio_open(&fmt->pb, path.c_str(), AVIO_FLAG_WRITE), 0);
  ASSERT_GE(avformat_write_header(fmt, nullptr), 0);
  AVPacket* pkt = av_packet_alloc();
  auto drain = [&] {
    while (avcodec_receive_packet(c, pkt) == 0) {
      av_packet_rescale_ts(pkt, c->time_base, st->time_base);
      pkt->stream_index = st->index;
      av_interleaved_write_frame(fmt, pkt);
    }
  };
  for (std::size_t k = 0; k < lumas.size(); ++k) {
    AVFrame* f = av_frame_alloc();
    f->format = c->pix_fmt;
    f->width = w;
    f->height = h;
    f->color_range = range;
    ASSERT_GE(av_frame_get_buffer(f, 0), 0);
    for (int r = 0; r < h; ++r)
      for (int col = 0; col < w; ++col) {
        const std::uint16_t y = lumas[k][static_cast<std::size_t>(r) * w + col];
        std::uint8_t* at = f->data[0] + r * f->linesize[0];
        if (rgb) {
          std::fill_n(at + 4 * col, 3, static_cast<std::uint8_t>(y));
          at[4 * col + 3] = 0;
        } else if (wide) {
          at[2 * col] = static_cast<std::uint8_t>(y & 0xff);
          at[2 * col + 1] = static_cast<std::uint8_t>(y >> 8);
        } else {
          at[col] = static_cast<std::uint8_t>(y);
        }
      }
    for (int p = 1; p < 3 && !rgb; ++p)
      for (int r = 0; r < h / 2; ++r) std::fill_n(f->data[p] + r * f->linesize[p], (wide ? 2 : 1) * w / 2, 128 + 40 * (p == 1 ? 1 : -1));
    f->pts = static_cast<std::int64_t>(k) * 40;
    avcodec_send_frame(c, f);
    av_frame_free(&f);
    drain();
  }
  avcodec_send_frame(c, nullptr);
  drain();
  av_write_trailer(fmt);
  avio_closep(&fmt->pb);
  av_packet_free(&pkt);
  avcodec_free_context(&c);
  avformat_free_context(fmt);
}

TEST(VideoFile, YuvGivesItsLumaStretchedFromTheVideoRangeOrAsStoredAtFullRange) {
  std::mt19937 rng(5);
  TempDir tmp;
  const int w = 48, h = 32;
  for (const int bits : {8, 16})
  for (const AVColorRange range : {AVCOL_RANGE_MPEG, AVCOL_RANGE_JPEG}) {
    SCOPED_TRACE(std::to_string(bits) + " bits, " + (range == AVCOL_RANGE_JPEG ? "full range" : "video range"));
    std::vector<std::vector<std::uint16_t>> lumas(3, std::vector<std::uint16_t>(static_cast<std::size_t>(w) * h));
    std::uniform_int_distribution<int> any(0, (1 << bits) - 1);
    for (auto& l : lumas)
      for (auto& v : l) v = static_cast<std::uint16_t>(any(rng));
    const std::string path = tmp.path(std::to_string(bits) + (range == AVCOL_RANGE_JPEG ? "full.mkv" : "video.mkv"));
    writeYuvVideo(path, lumas, w, h, range, bits == 8 ? AV_PIX_FMT_YUV420P : AV_PIX_FMT_YUV420P16LE);
    VideoReader reader(path);
    EXPECT_EQ(reader.info().pixel_format, bits == 8 ? "yuv420p" : "yuv420p16le");
    EXPECT_EQ(reader.info().bits, bits);
    const double lo = 16 << (bits - 8), span = 219 << (bits - 8), top = (1 << bits) - 1;
    for (std::size_t k = 0; k < lumas.size(); ++k) {
      const auto d = reader.next();
      ASSERT_TRUE(d);
      EXPECT_EQ(d->offset_ns, static_cast<TimeNs>(k) * 40 * kNsPerMs);
      for (std::size_t i = 0; i < lumas[k].size(); ++i) {
        const int y = lumas[k][i];
        // Video range: 16 is black, 235 white, beyond them clipped.
        const long expect = range == AVCOL_RANGE_JPEG ? y : std::clamp(std::lround((y - lo) * top / span), 0L, static_cast<long>(top));
        ASSERT_EQ(d->image.pixels[i], expect) << "frame " << k << " pixel " << i << " luma " << y;
      }
    }
  }
}

// RGB (a screen recording kept as RGB) goes through libswscale to grey: a grey picture
// keeps its values, black stays black and white white (full range, not video range).
TEST(VideoFile, RgbIsConvertedToGreyKeepingTheWholeRange) {
  TempDir tmp;
  const int w = 64, h = 32;
  std::vector<std::vector<std::uint16_t>> values(2, std::vector<std::uint16_t>(static_cast<std::size_t>(w) * h));
  for (std::size_t i = 0; i < values[0].size(); ++i) {
    values[0][i] = static_cast<std::uint16_t>(i % 256);          // every value, a ramp
    values[1][i] = static_cast<std::uint16_t>((i * 37) % 256);  // and scattered
  }
  const std::string path = tmp.path("rgb.mkv");
  writeYuvVideo(path, values, w, h, AVCOL_RANGE_JPEG, AV_PIX_FMT_BGR0);
  VideoReader reader(path);
  EXPECT_EQ(reader.info().pixel_format, "bgr0");
  EXPECT_EQ(reader.info().bits, 8);
  for (std::size_t k = 0; k < values.size(); ++k) {
    const auto d = reader.next();
    ASSERT_TRUE(d);
    for (std::size_t i = 0; i < values[k].size(); ++i)
      ASSERT_NEAR(d->image.pixels[i], values[k][i], 1) << "frame " << k << " pixel " << i;
  }
}

TEST(VideoFile, ACropKeepsThatRectangleAndOneOutsideThePictureIsNamed) {
  std::mt19937 rng(3);
  TempDir tmp;
  const std::string path = tmp.path("crop.mkv");
  const GreyImage img = randomImage(rng, 64, 48, 8);
  {
    VideoWriter writer(path, 64, 48, 8);
    writer.write(img, 0);
  }
  VideoReader reader(path, VideoCrop{10, 5, 40, 30});
  EXPECT_EQ(reader.info().width, 40);
  EXPECT_EQ(reader.info().height, 30);
  const auto d = reader.next();
  ASSERT_TRUE(d);
  for (int r = 0; r < 30; ++r)
    for (int c = 0; c < 40; ++c) ASSERT_EQ(d->image.at(c, r), img.at(c + 10, r + 5)) << c << "," << r;

  const std::string outside = errorOf([&] { VideoReader(path, VideoCrop{30, 0, 40, 30}); });
  EXPECT_NE(outside.find(path), std::string::npos) << outside;
  EXPECT_NE(outside.find("outside its 64x48 picture"), std::string::npos) << outside;
  EXPECT_NE(errorOf([] { parseVideoCrop("1,2,3", "--crop"); }).find("--crop"), std::string::npos);
  EXPECT_NE(errorOf([] { parseVideoCrop("99999999999,0,16,16", "--crop"); }).find("--crop"), std::string::npos);
  EXPECT_NE(errorOf([] { parseVideoCrop("1,2,30,40,", "--crop"); }).find("--crop"), std::string::npos);
  // At the very edge it fits; a corner that would overflow an int does not.
  EXPECT_EQ(VideoReader(path, VideoCrop{24, 18, 40, 30}).info().width, 40);
  EXPECT_NE(errorOf([&] { VideoReader(path, VideoCrop{2147483640, 0, 16, 16}); }).find("outside"), std::string::npos);
  EXPECT_EQ(parseVideoCrop("4,5,100,80", "--crop").width, 100);
}

TEST(VideoFile, NotAVideoAndMissingFilesAreNamed) {
  TempDir tmp;
  const std::string text = tmp.path("notes.mkv");
  std::ofstream(text) << "not a video at all\n";
  const std::string bad = errorOf([&] { VideoReader r(text); });
  EXPECT_NE(bad.find(text), std::string::npos) << bad;
  const std::string missing = errorOf([&] { VideoReader r(tmp.path("none.mp4")); });
  EXPECT_NE(missing.find("none.mp4"), std::string::npos) << missing;
  EXPECT_TRUE(isVideoFileName("a/b/run.MKV"));
  EXPECT_TRUE(isVideoFileName("capture.mp4"));
  EXPECT_FALSE(isVideoFileName("IM5.dcm"));
}

// A recording cut short (a full disk, a crash): what is there plays, then the stream
// ends; nothing throws out of the source (its thread would end the process). A frame
// damaged inside is played marked corrupt (never live), the others whole.
TEST(VideoReplay, AFileCutShortPlaysWhatItHoldsAndADamagedFrameIsMarkedCorrupt) {
  std::mt19937 rng(9);
  TempDir tmp;
  const std::string path = tmp.path("cut.mkv");
  {
    VideoWriter writer(path, 64, 64, 12);
    for (int k = 0; k < 10; ++k) writer.write(randomImage(rng, 64, 64, 12), k * 33 * kNsPerMs);
  }
  fs::resize_file(path, fs::file_size(path) * 6 / 10);
  StepClock clock;
  VideoReplayFrameSource source(path, std::nullopt, clock);
  const std::size_t indexed = source.frameOffsets().size();
  EXPECT_GE(indexed, 4u);
  EXPECT_LT(indexed, 10u);
  std::size_t got = 0;
  std::thread consumer([&] {
    while (source.next()) ++got;
  });
  for (std::uint64_t k = 0; k < indexed; ++k) clock.advanceTo(clock.origin() + replayTime(source.frameOffsets(), k));
  consumer.join();
  EXPECT_GE(got + 1, indexed);  // the last packet may be the one cut through
  EXPECT_LE(got, indexed);

  // Garbage inside a frame's packet: FFV1's slice CRC catches it, the decoder conceals
  // it, and that frame is marked corrupt (never live); the others are whole.
  const std::string bad = tmp.path("bad.mkv");
  std::vector<GreyImage> written;
  {
    VideoWriter writer(bad, 64, 64, 12);
    for (int k = 0; k < 10; ++k) {
      written.push_back(randomImage(rng, 64, 64, 12));
      writer.write(written.back(), k * 33 * kNsPerMs);
    }
  }
  {
    std::fstream f(bad, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(static_cast<std::streamoff>(fs::file_size(bad) / 2));
    const std::string junk(300, '\x5a');
    f.write(junk.data(), static_cast<std::streamsize>(junk.size()));
  }
  StepClock clock2;
  VideoReplayFrameSource damaged(bad, std::nullopt, clock2);
  std::vector<Frame> frames;
  std::thread consumer2([&] {
    while (auto f = damaged.next()) frames.push_back(std::move(*f));
  });
  for (std::uint64_t k = 0; k < damaged.frameOffsets().size(); ++k)
    clock2.advanceTo(clock2.origin() + replayTime(damaged.frameOffsets(), k));
  consumer2.join();
  ASSERT_EQ(frames.size(), 10u);  // every frame played, the damaged one too
  std::size_t corrupt = 0;
  for (std::size_t k = 0; k < frames.size(); ++k) {
    if (frames[k].corrupt) ++corrupt;
    else EXPECT_EQ(frames[k].image.pixels, written[k].pixels) << "frame " << k << " is not marked corrupt";
  }
  EXPECT_GE(corrupt, 1u);
  EXPECT_LE(corrupt, 2u);
}

TEST(VideoFile, TimesThatDoNotIncreaseAreRefusedWhenWritten) {
  TempDir tmp;
  VideoWriter writer(tmp.path("t.mkv"), 16, 16, 8);
  writer.write(GreyImage(16, 16, 8), 0);
  EXPECT_THROW(writer.write(GreyImage(16, 16, 8), 400'000), RuntimeFailure);  // same millisecond
}

// ---------------------------------------------------------------------------------

std::string writeTrack(const TempDir& tmp, const std::string& text) {
  const std::string path = tmp.path("track.jsonl");
  std::ofstream(path) << text;
  return path;
}

TEST(AngulationTrack, SamplesRoundTripWithOptionalTableAndMoving) {
  TempDir tmp;
  const std::string path = writeTrack(tmp,
                                      "{\"t_s\": -0.5, \"primary_deg\": -30.1, \"secondary_deg\": 0.2, \"sid_mm\": 1195, "
                                      "\"sod_mm\": 785}\n\n"
                                      "{\"t_s\": 0.25, \"primary_deg\": 12, \"secondary_deg\": -20, \"sid_mm\": 1000, "
                                      "\"sod_mm\": 750, \"table_mm\": [1, 2.5, -3], \"moving\": true}\n");
  const auto track = readAngulationTrack(path);
  ASSERT_EQ(track.size(), 2u);
  EXPECT_EQ(track[0].t_ns, -500'000'000);
  EXPECT_DOUBLE_EQ(track[0].angulation.primary_deg, -30.1);
  EXPECT_EQ(track[0].angulation.table_mm, Eigen::Vector3d::Zero());
  EXPECT_FALSE(track[0].angulation.moving);
  EXPECT_EQ(track[1].t_ns, 250'000'000);
  EXPECT_EQ(track[1].angulation.table_mm, Eigen::Vector3d(1, 2.5, -3));
  EXPECT_TRUE(track[1].angulation.moving);

  const std::string again = tmp.path("again.jsonl");
  writeAngulationTrack(again, track);
  const auto back = readAngulationTrack(again);
  ASSERT_EQ(back.size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(back[i].t_ns, track[i].t_ns);
    EXPECT_EQ(back[i].angulation.sid_mm, track[i].angulation.sid_mm);
    EXPECT_EQ(back[i].angulation.table_mm, track[i].angulation.table_mm);
    EXPECT_EQ(back[i].angulation.moving, track[i].angulation.moving);
  }
}

TEST(AngulationTrack, EveryFaultNamesTheFileTheLineAndTheKey) {
  TempDir tmp;
  const std::string good = "{\"t_s\": 0, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700}\n";
  struct Case {
    std::string second_line;
    std::string expect;
  };
  const std::vector<Case> cases = {
      {"{\"t_s\": 1, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000}", ":2: sod_mm missing"},
      {"{\"t_s\": 1, \"primary_deg\": 200, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700}",
       ":2: primary_deg: 200"},
      {"{\"t_s\": 1, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700, \"tabel_mm\": 1}",
       ":2: unknown key 'tabel_mm'"},
      {"{\"t_s\": 0, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700}",
       ":2: t_s is not after"},
      {"{\"t_s\": 1, \"primary_deg\": \"1\", \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700}",
       ":2: primary_deg: \"1\" is not a number"},
      {"{\"t_s\": 1, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 700, \"sod_mm\": 900}",
       ":2: sod_mm 900"},
      {"{\"t_s\": 1, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700, \"table_mm\": [1, 2]}",
       ":2: table_mm: [1,2] is not 3 numbers"},
      {"{\"t_s\": 1, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700, \"moving\": 1}",
       ":2: moving: 1 is not true or false"},
      {"{\"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700}", ":2: t_s missing"},
      {"{\"t_s\": 1, ", ":2: not JSON"},
      {"{\"t_s\": 1e999, \"primary_deg\": 1}", ":2: not JSON"},  // found by the fuzz target
      {"{\"t_s\": 1e12, \"primary_deg\": 1, \"secondary_deg\": 2, \"sid_mm\": 1000, \"sod_mm\": 700}",
       ":2: t_s: "},
  };
  for (const Case& c : cases) {
    const std::string path = writeTrack(tmp, good + c.second_line + "\n");
    const std::string error = errorOf([&] { readAngulationTrack(path); });
    EXPECT_NE(error.find(path + c.expect), std::string::npos) << "expected '" << c.expect << "' in: " << error;
  }
  EXPECT_NE(errorOf([&] { readAngulationTrack(writeTrack(tmp, "\n")); }).find("no samples"), std::string::npos);
  EXPECT_NE(errorOf([&] { readAngulationTrack(tmp.path("absent.jsonl")); }).find("absent.jsonl: cannot open"),
            std::string::npos);
}

// The sources on a step clock: frames at the container's times, looped after the end
// as replayTime says; samples at theirs (one before the first frame at the origin).
TEST(VideoReplay, FramesAndSamplesComeAtTheirRecordedTimes) {
  std::mt19937 rng(11);
  TempDir tmp;
  const std::string path = tmp.path("r.mkv");
  const std::vector<TimeNs> times = {0, 40 * kNsPerMs, 100 * kNsPerMs};
  std::vector<GreyImage> frames;
  {
    VideoWriter writer(path, 32, 32, 12);
    for (TimeNs t : times) {
      frames.push_back(randomImage(rng, 32, 32, 12));
      writer.write(frames.back(), t);
    }
  }
  StepClock clock;
  VideoReplayFrameSource source(path, std::nullopt, clock, 5);
  EXPECT_EQ(source.frameOffsets(), times);
  std::vector<Frame> got;
  std::thread consumer([&] {
    while (auto f = source.next()) got.push_back(std::move(*f));
  });
  for (std::uint64_t k = 0; k < 5; ++k) clock.advanceTo(clock.origin() + replayTime(times, k));
  consumer.join();
  ASSERT_EQ(got.size(), 5u);
  const std::vector<TimeNs> expected_ms = {0, 40, 100, 150, 190};  // looped after one mean interval (50 ms)
  for (std::uint64_t k = 0; k < 5; ++k) {
    EXPECT_EQ(got[k].sequence, k);
    EXPECT_EQ(got[k].t_capture_ns, clock.origin() + expected_ms[k] * kNsPerMs);
    EXPECT_EQ(got[k].image.pixels, frames[k % 3].pixels) << "frame " << k;
    EXPECT_EQ(got[k].image.bits, 12);
  }
  EXPECT_EQ(replayTime(times, 3), 150 * kNsPerMs);  // one mean interval after the last frame

  StepClock clock2;
  std::vector<TrackSample> track(2);
  track[0].t_ns = -kNsPerS;
  track[1].t_ns = 60 * kNsPerMs;
  TrackReplayAngulationSource samples("track", track, clock2);
  std::vector<Timed<Angulation>> seen;
  std::thread reader([&] {
    while (auto s = samples.next()) seen.push_back(*s);
  });
  clock2.advanceTo(clock2.origin() + 100 * kNsPerMs);
  reader.join();
  ASSERT_EQ(seen.size(), 2u);
  EXPECT_EQ(seen[0].t_ns, clock2.origin() - kNsPerS);
  EXPECT_EQ(seen[1].t_ns, clock2.origin() + 60 * kNsPerMs);

  // Looped with the video: each loop's samples one loop length later, as its frames.
  StepClock clock3;
  track[0].t_ns = 0;
  TrackReplayAngulationSource looped("track", track, clock3, 2, replayTime(times, 3));
  seen.clear();
  std::thread looped_reader([&] {
    while (auto s = looped.next()) seen.push_back(*s);
  });
  clock3.advanceTo(clock3.origin() + 400 * kNsPerMs);
  looped_reader.join();
  ASSERT_EQ(seen.size(), 4u);
  const std::vector<TimeNs> sample_ms = {0, 60, 150, 210};
  for (std::size_t i = 0; i < 4; ++i) EXPECT_EQ(seen[i].t_ns, clock3.origin() + sample_ms[i] * kNsPerMs) << i;
}

}  // namespace
}  // namespace carmd::drivers
