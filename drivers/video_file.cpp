#include "drivers/video_file.hpp"

extern "C" {
#include <libavcodec/avcodec.h>
#include <libavformat/avformat.h>
#include <libavutil/imgutils.h>
#include <libavutil/pixdesc.h>
#include <libswscale/swscale.h>
}

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cstdlib>
#include <filesystem>
#include <cstdarg>
#include <cstdio>

namespace carmd::drivers {
namespace {

std::string avError(int code) {
  char text[AV_ERROR_MAX_STRING_SIZE] = {};
  av_strerror(code, text, sizeof text);
  return text;
}

constexpr AVRational kNs{1, 1'000'000'000};
constexpr const char* kBitsTag = "CARMD_BITS";  // a stream tag: the frames' significant bits

struct FormatCloser {
  void operator()(AVFormatContext* f) const { avformat_close_input(&f); }
};
struct CodecFreer {
  void operator()(AVCodecContext* c) const { avcodec_free_context(&c); }
};
struct FrameFreer {
  void operator()(AVFrame* f) const { av_frame_free(&f); }
};
struct PacketFreer {
  void operator()(AVPacket* p) const { av_packet_free(&p); }
};
using FormatPtr = std::unique_ptr<AVFormatContext, FormatCloser>;
using CodecPtr = std::unique_ptr<AVCodecContext, CodecFreer>;
using FramePtr = std::unique_ptr<AVFrame, FrameFreer>;
using PacketPtr = std::unique_ptr<AVPacket, PacketFreer>;

// The decoder this thread is running now, and whether it logged an error since the
// last frame it gave: FFmpeg 5.1's FFV1 conceals a slice whose CRC fails (it copies
// the previous frame's) and reports it only in its log.
thread_local const AVCodecContext* t_decoding = nullptr;
thread_local bool t_decoder_error = false;

// FFmpeg's own messages into carmd's log: its errors as warnings (carmd's exception
// says what failed), the rest at debug.
void logThroughSpdlog() {
  static const bool once = [] {
    av_log_set_callback([](void* avcl, int level, const char* fmt, va_list args) {
      if (level <= AV_LOG_ERROR && avcl && avcl == t_decoding) t_decoder_error = true;
      if (level > AV_LOG_WARNING && !spdlog::should_log(spdlog::level::debug)) return;
      char line[512];
      int prefix = 1;
      av_log_format_line(avcl, level, fmt, args, line, sizeof line, &prefix);
      std::string text(line);
      while (!text.empty() && (text.back() == '\n' || text.back() == '\r')) text.pop_back();
      if (level <= AV_LOG_WARNING) spdlog::warn("ffmpeg: {}", text);
      else spdlog::debug("ffmpeg: {}", text);
    });
    return true;
  }();
  (void)once;
}

FormatPtr openInput(const std::string& path) {
  logThroughSpdlog();
  AVFormatContext* raw = nullptr;
  if (const int rc = avformat_open_input(&raw, path.c_str(), nullptr, nullptr); rc < 0)
    throw VideoError(path + ": cannot open as a video file (" + avError(rc) + ")");
  FormatPtr fmt(raw);
  if (const int rc = avformat_find_stream_info(fmt.get(), nullptr); rc < 0)
    throw VideoError(path + ": cannot read its streams (" + avError(rc) + ")");
  return fmt;
}

// Grey formats copied as stored: their bits per sample, or 0 (convert).
int storedGreyBits(AVPixelFormat f) {
  switch (f) {
    case AV_PIX_FMT_GRAY8: return 8;
    case AV_PIX_FMT_GRAY9LE: case AV_PIX_FMT_GRAY9BE: return 9;
    case AV_PIX_FMT_GRAY10LE: case AV_PIX_FMT_GRAY10BE: return 10;
    case AV_PIX_FMT_GRAY12LE: case AV_PIX_FMT_GRAY12BE: return 12;
    case AV_PIX_FMT_GRAY14LE: case AV_PIX_FMT_GRAY14BE: return 14;
    case AV_PIX_FMT_GRAY16LE: case AV_PIX_FMT_GRAY16BE: return 16;
    default: return 0;
  }
}

// Planar YUV (the luma alone in plane 0, one sample per pixel): its luma bits, or 0.
int planarLumaBits(AVPixelFormat f) {
  const AVPixFmtDescriptor* d = av_pix_fmt_desc_get(f);
  if (!d || (d->flags & (AV_PIX_FMT_FLAG_RGB | AV_PIX_FMT_FLAG_PAL | AV_PIX_FMT_FLAG_BITSTREAM |
                         AV_PIX_FMT_FLAG_HWACCEL | AV_PIX_FMT_FLAG_FLOAT)) ||
      !(d->flags & AV_PIX_FMT_FLAG_PLANAR) || d->nb_components < 3)
    return 0;
  const AVComponentDescriptor& y = d->comp[0];
  if (y.plane != 0 || y.shift != 0 || y.offset != 0 || y.step != (y.depth > 8 ? 2 : 1) || y.depth > 16) return 0;
  return y.depth;
}

}  // namespace

bool isVideoFileName(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext == ".mkv" || ext == ".mp4" || ext == ".avi" || ext == ".mov" || ext == ".webm" || ext == ".m4v";
}

VideoCrop parseVideoCrop(const std::string& text, const std::string& what) {
  int v[4] = {};
  const char* p = text.data();
  const char* end = text.data() + text.size();
  bool ok = true;
  for (int i = 0; i < 4 && ok; ++i) {
    const auto [next, ec] = std::from_chars(p, end, v[i]);
    ok = ec == std::errc() && next != p && (i == 3 ? next == end : next != end && *next == ',');
    p = next + (i < 3 ? 1 : 0);
  }
  const VideoCrop c{v[0], v[1], v[2], v[3]};
  if (!ok || c.x < 0 || c.y < 0 || c.width < 16 || c.height < 16 || c.width > 8192 || c.height > 8192)
    throw VideoError(what + ": '" + text + "' is not X,Y,W,H (pixels, X and Y >= 0, W and H 16..8192)");
  return c;
}

struct VideoReader::Impl {
  FormatPtr fmt;
  CodecPtr codec;
  FramePtr frame{av_frame_alloc()};
  PacketPtr packet{av_packet_alloc()};
  SwsContext* sws = nullptr;
  int stream = -1;
  AVRational time_base{1, 1};
  std::int64_t first_ts = 0;
  int source_width = 0, source_height = 0;
  std::optional<VideoCrop> crop;
  bool input_done = false;
  std::uint64_t decoded = 0;

  ~Impl() { sws_freeContext(sws); }
};

VideoReader::VideoReader(const std::string& path, std::optional<VideoCrop> crop)
    : impl_(std::make_unique<Impl>()) {
  Impl& m = *impl_;
  info_.path = path;
  m.fmt = openInput(path);
  const AVCodec* decoder = nullptr;
  m.stream = av_find_best_stream(m.fmt.get(), AVMEDIA_TYPE_VIDEO, -1, -1, &decoder, 0);
  if (m.stream < 0 || !decoder)
    throw VideoError(path + ": no video stream FFmpeg can decode (" + avError(m.stream) + ")");
  const AVStream* st = m.fmt->streams[m.stream];
  m.time_base = st->time_base;
  info_.codec = decoder->name;
  m.source_width = st->codecpar->width;
  m.source_height = st->codecpar->height;
  if (m.source_width < 16 || m.source_height < 16 || m.source_width > 8192 || m.source_height > 8192)
    throw VideoError(path + ": a video of " + std::to_string(m.source_width) + "x" +
                     std::to_string(m.source_height) + " pixels (16..8192 each way)");
  const auto pix = static_cast<AVPixelFormat>(st->codecpar->format);
  const AVPixFmtDescriptor* desc = av_pix_fmt_desc_get(pix);
  if (!desc) throw VideoError(path + ": pixel format unknown to FFmpeg");
  info_.pixel_format = desc->name;
  const int stored = storedGreyBits(pix);
  const int luma = planarLumaBits(pix);
  info_.bits = stored ? stored : luma ? luma : (desc->comp[0].depth > 8 ? 16 : 8);
  if (const AVDictionaryEntry* tag = av_dict_get(st->metadata, kBitsTag, nullptr, 0); tag && stored) {
    const int b = std::atoi(tag->value);
    if (b < 8 || b > stored) throw VideoError(path + ": its " + kBitsTag + " tag says " + tag->value + " bits, in " + desc->name);
    info_.bits = b;
  }
  m.crop = crop;
  info_.width = m.source_width;
  info_.height = m.source_height;
  if (crop) {
    if (crop->x < 0 || crop->y < 0 || crop->width < 1 || crop->height < 1 || crop->x > m.source_width - crop->width ||
        crop->y > m.source_height - crop->height)
      throw VideoError(path + ": crop " + std::to_string(crop->x) + "," + std::to_string(crop->y) + "," +
                       std::to_string(crop->width) + "," + std::to_string(crop->height) + " lies outside its " +
                       std::to_string(m.source_width) + "x" + std::to_string(m.source_height) + " picture");
    info_.width = crop->width;
    info_.height = crop->height;
  }

  // The index: every packet's presentation time (the decode-order dts where a muxer
  // gave none), sorted into display order. A second demuxer, so decoding starts at 0.
  {
    FormatPtr scan = openInput(path);
    PacketPtr p(av_packet_alloc());
    std::vector<std::int64_t> ts;
    while (av_read_frame(scan.get(), p.get()) >= 0) {
      if (p->stream_index == m.stream && !(p->flags & AV_PKT_FLAG_DISCARD)) {
        const std::int64_t t = p->pts != AV_NOPTS_VALUE ? p->pts : p->dts;
        if (t == AV_NOPTS_VALUE) throw VideoError(path + ": video packet " + std::to_string(ts.size() + 1) + " has no timestamp");
        ts.push_back(t);
      }
      av_packet_unref(p.get());
    }
    if (ts.empty()) throw VideoError(path + ": its video stream has no frames");
    std::sort(ts.begin(), ts.end());
    if (std::adjacent_find(ts.begin(), ts.end()) != ts.end())
      spdlog::warn("{}: frames share a timestamp; in step mode the later of two replaces the earlier", path);
    m.first_ts = ts.front();
    for (std::int64_t t : ts) info_.frame_offsets_ns.push_back(av_rescale_q(t - m.first_ts, m.time_base, kNs));
  }

  m.codec.reset(avcodec_alloc_context3(decoder));
  if (!m.codec) throw RuntimeFailure("video: out of memory for a decoder");
  if (const int rc = avcodec_parameters_to_context(m.codec.get(), st->codecpar); rc < 0)
    throw VideoError(path + ": decoder parameters refused (" + avError(rc) + ")");
  m.codec->thread_count = 1;  // frames in order, one at a time: the source thread is the decoder
  m.codec->err_recognition |= AV_EF_CRCCHECK;
  if (const int rc = avcodec_open2(m.codec.get(), decoder, nullptr); rc < 0)
    throw VideoError(path + ": cannot open the " + info_.codec + " decoder (" + avError(rc) + ")");
}

VideoReader::~VideoReader() = default;

std::optional<VideoReader::Decoded> VideoReader::next() {
  Impl& m = *impl_;
  const std::string& path = info_.path;
  // A frame that does not decode: a black picture in its place, marked damaged, so
  // the frames after it keep their times.
  auto damaged = [&](const char* what, int rc) {
    ++m.decoded;
    t_decoder_error = false;
    spdlog::warn("{}: frame {} {} ({}): marked corrupt", path, m.decoded, what, avError(rc));
    Decoded out;
    out.image = GreyImage(info_.width, info_.height, info_.bits);
    out.offset_ns = -1;  // not known
    out.damaged = true;
    return out;
  };
  t_decoding = m.codec.get();
  struct Clear {
    ~Clear() { t_decoding = nullptr; }
  } clear;
  for (;;) {
    const int rc = avcodec_receive_frame(m.codec.get(), m.frame.get());
    if (rc == AVERROR_EOF) return std::nullopt;
    if (rc == 0) break;
    if (rc != AVERROR(EAGAIN)) return damaged("does not decode", rc);
    if (m.input_done) return std::nullopt;
    // Feed the decoder the next packet of our stream (or the end).
    int read = 0;
    while ((read = av_read_frame(m.fmt.get(), m.packet.get())) >= 0 && m.packet->stream_index != m.stream)
      av_packet_unref(m.packet.get());
    const int sent = avcodec_send_packet(m.codec.get(), read >= 0 ? m.packet.get() : nullptr);
    if (read >= 0) av_packet_unref(m.packet.get());
    else m.input_done = true;
    if (sent < 0 && sent != AVERROR_EOF && sent != AVERROR(EAGAIN)) return damaged("is refused by the decoder", sent);
  }
  AVFrame& f = *m.frame;
  if (f.width != m.source_width || f.height != m.source_height)
    throw VideoError(path + ": frame " + std::to_string(m.decoded + 1) + " is " + std::to_string(f.width) + "x" +
                     std::to_string(f.height) + ", the stream " + std::to_string(m.source_width) + "x" +
                     std::to_string(m.source_height));
  Decoded out;
  // A concealed error (a slice whose CRC failed, a lost reference): the picture comes,
  // damaged, and must not be shown live.
  out.damaged = (f.flags & AV_FRAME_FLAG_CORRUPT) != 0 || f.decode_error_flags != 0 || t_decoder_error;
  if (out.damaged) spdlog::warn("{}: frame {} is damaged (the decoder concealed errors): marked corrupt", path, m.decoded + 1);
  t_decoder_error = false;
  const std::int64_t ts = f.best_effort_timestamp != AV_NOPTS_VALUE ? f.best_effort_timestamp : f.pts;
  out.offset_ns = ts == AV_NOPTS_VALUE ? 0 : av_rescale_q(ts - m.first_ts, m.time_base, kNs);
  ++m.decoded;

  const auto pix = static_cast<AVPixelFormat>(f.format);
  GreyImage full(f.width, f.height, info_.bits);
  if (const int stored = storedGreyBits(pix)) {
    if (pix != static_cast<AVPixelFormat>(m.fmt->streams[m.stream]->codecpar->format))
      throw VideoError(path + ": frame " + std::to_string(m.decoded) + " changes pixel format");
    const bool big_endian = av_pix_fmt_desc_get(pix)->flags & AV_PIX_FMT_FLAG_BE;
    for (int r = 0; r < f.height; ++r) {
      const std::uint8_t* row = f.data[0] + static_cast<std::ptrdiff_t>(r) * f.linesize[0];
      std::uint16_t* dst = &full.pixels[static_cast<std::size_t>(r) * f.width];
      if (stored == 8) {
        for (int c = 0; c < f.width; ++c) dst[c] = row[c];
      } else {
        for (int c = 0; c < f.width; ++c)
          dst[c] = big_endian ? static_cast<std::uint16_t>(row[2 * c] << 8 | row[2 * c + 1])
                              : static_cast<std::uint16_t>(row[2 * c + 1] << 8 | row[2 * c]);
      }
    }
    if (info_.bits < stored) {
      const std::uint16_t top = full.maxValue();
      if (std::any_of(full.pixels.begin(), full.pixels.end(), [top](std::uint16_t v) { return v > top; }))
        throw VideoError(path + ": frame " + std::to_string(m.decoded) + " has values above its " +
                         std::to_string(info_.bits) + " bits (" + kBitsTag + ")");
    }
  } else if (const int luma = planarLumaBits(pix)) {
    // The luma plane as it is (full range, JPEG), or stretched from the video range
    // (16..235 at 8 bits, scaled with the depth) that YUV has unless it says otherwise.
    if (pix != static_cast<AVPixelFormat>(m.fmt->streams[m.stream]->codecpar->format))
      throw VideoError(path + ": frame " + std::to_string(m.decoded) + " changes pixel format");
    const bool big_endian = av_pix_fmt_desc_get(pix)->flags & AV_PIX_FMT_FLAG_BE;
    const bool full_range = f.color_range == AVCOL_RANGE_JPEG;
    const int lo = 16 << (luma - 8), span = 219 << (luma - 8), top = full.maxValue();
    for (int r = 0; r < f.height; ++r) {
      const std::uint8_t* row = f.data[0] + static_cast<std::ptrdiff_t>(r) * f.linesize[0];
      std::uint16_t* dst = &full.pixels[static_cast<std::size_t>(r) * f.width];
      for (int c = 0; c < f.width; ++c) {
        const int y = luma == 8 ? row[c] : big_endian ? row[2 * c] << 8 | row[2 * c + 1] : row[2 * c + 1] << 8 | row[2 * c];
        const std::int64_t v = full_range ? y : ((std::int64_t{y} - lo) * top + span / 2) / span;
        dst[c] = static_cast<std::uint16_t>(std::clamp<std::int64_t>(v, 0, top));
      }
    }
  } else {
    const AVPixelFormat grey = info_.bits > 8 ? AV_PIX_FMT_GRAY16LE : AV_PIX_FMT_GRAY8;
    m.sws = sws_getCachedContext(m.sws, f.width, f.height, pix, f.width, f.height, grey,
                                 SWS_POINT | SWS_BITEXACT | SWS_ACCURATE_RND, nullptr, nullptr, nullptr);
    if (!m.sws) throw VideoError(path + ": no conversion from " + info_.pixel_format + " to grey");
    const int bytes = info_.bits > 8 ? 2 : 1;
    std::vector<std::uint8_t> plane(static_cast<std::size_t>(f.width) * f.height * bytes);
    std::uint8_t* dst[4] = {plane.data(), nullptr, nullptr, nullptr};
    int stride[4] = {f.width * bytes, 0, 0, 0};
    if (sws_scale(m.sws, f.data, f.linesize, 0, f.height, dst, stride) != f.height) {
      av_frame_unref(m.frame.get());
      return damaged("is not converted to grey", AVERROR(EINVAL));
    }
    for (std::size_t i = 0; i < full.pixels.size(); ++i)
      full.pixels[i] = bytes == 2 ? static_cast<std::uint16_t>(plane[2 * i + 1] << 8 | plane[2 * i]) : plane[i];
  }
  av_frame_unref(m.frame.get());

  if (!m.crop) {
    out.image = std::move(full);
    return out;
  }
  const VideoCrop& c = *m.crop;
  out.image = GreyImage(c.width, c.height, info_.bits);
  for (int r = 0; r < c.height; ++r)
    std::copy_n(&full.pixels[static_cast<std::size_t>(c.y + r) * full.width + c.x], c.width,
                &out.image.pixels[static_cast<std::size_t>(r) * c.width]);
  return out;
}

// ---------------------------------------------------------------------------------

struct VideoWriter::Impl {
  std::string path;
  AVFormatContext* fmt = nullptr;
  CodecPtr codec;
  AVStream* stream = nullptr;
  FramePtr frame{av_frame_alloc()};
  PacketPtr packet{av_packet_alloc()};
  int width = 0, height = 0, bits = 8;
  std::int64_t last_pts = AV_NOPTS_VALUE;
  bool open = false;

  void drain() {
    for (;;) {
      const int rc = avcodec_receive_packet(codec.get(), packet.get());
      if (rc == AVERROR(EAGAIN) || rc == AVERROR_EOF) return;
      if (rc < 0) throw RuntimeFailure(path + ": encoding failed (" + avError(rc) + ")", "video");
      av_packet_rescale_ts(packet.get(), codec->time_base, stream->time_base);
      packet->stream_index = stream->index;
      if (const int w = av_interleaved_write_frame(fmt, packet.get()); w < 0)
        throw RuntimeFailure(path + ": writing failed (" + avError(w) + ")", "video");
    }
  }
  ~Impl() {
    if (fmt && !(fmt->oformat->flags & AVFMT_NOFILE)) avio_closep(&fmt->pb);
    avformat_free_context(fmt);
  }
};

VideoWriter::VideoWriter(const std::string& path, int width, int height, int bits) : impl_(std::make_unique<Impl>()) {
  logThroughSpdlog();
  Impl& m = *impl_;
  m.path = path;
  m.width = width;
  m.height = height;
  m.bits = bits;
  if (const int rc = avformat_alloc_output_context2(&m.fmt, nullptr, "matroska", path.c_str()); rc < 0 || !m.fmt)
    throw RuntimeFailure(path + ": no Matroska muxer (" + avError(rc) + ")", "video");
  const AVCodec* encoder = avcodec_find_encoder(AV_CODEC_ID_FFV1);
  if (!encoder) throw RuntimeFailure("video: this FFmpeg has no FFV1 encoder");
  m.stream = avformat_new_stream(m.fmt, nullptr);
  m.codec.reset(avcodec_alloc_context3(encoder));
  if (!m.stream || !m.codec) throw RuntimeFailure("video: out of memory for an encoder");
  AVCodecContext& c = *m.codec;
  c.width = width;
  c.height = height;
  c.pix_fmt = bits > 8 ? AV_PIX_FMT_GRAY16LE : AV_PIX_FMT_GRAY8;
  c.time_base = AVRational{1, 1000};  // Matroska's own resolution
  c.gop_size = 1;
  c.level = 3;
  c.thread_count = 1;
  if (m.fmt->oformat->flags & AVFMT_GLOBALHEADER) c.flags |= AV_CODEC_FLAG_GLOBAL_HEADER;
  AVDictionary* options = nullptr;
  av_dict_set(&options, "slicecrc", "1", 0);
  const int opened = avcodec_open2(&c, encoder, &options);
  av_dict_free(&options);
  if (opened < 0) throw RuntimeFailure(path + ": cannot open the FFV1 encoder (" + avError(opened) + ")", "video");
  if (const int rc = avcodec_parameters_from_context(m.stream->codecpar, &c); rc < 0)
    throw RuntimeFailure(path + ": encoder parameters (" + avError(rc) + ")", "video");
  m.stream->time_base = c.time_base;
  // gray16le holds 9..16 bits: the significant bits go along as a stream tag.
  av_dict_set_int(&m.stream->metadata, kBitsTag, bits, 0);
  if (const int rc = avio_open(&m.fmt->pb, path.c_str(), AVIO_FLAG_WRITE); rc < 0)
    throw RuntimeFailure(path + ": cannot create (" + avError(rc) + ")", "video");
  if (const int rc = avformat_write_header(m.fmt, nullptr); rc < 0)
    throw RuntimeFailure(path + ": cannot write the header (" + avError(rc) + ")", "video");
  m.frame->format = c.pix_fmt;
  m.frame->width = width;
  m.frame->height = height;
  if (av_frame_get_buffer(m.frame.get(), 0) < 0) throw RuntimeFailure("video: out of memory for a frame");
  m.open = true;
}

VideoWriter::~VideoWriter() {
  try {
    close();
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
  }
}

void VideoWriter::write(const GreyImage& image, TimeNs offset_ns) {
  Impl& m = *impl_;
  if (!m.open) throw RuntimeFailure(m.path + ": written after close", "video");
  if (image.width != m.width || image.height != m.height)
    throw RuntimeFailure(m.path + ": a " + std::to_string(image.width) + "x" + std::to_string(image.height) +
                             " frame in a " + std::to_string(m.width) + "x" + std::to_string(m.height) + " video",
                         "video");
  const std::int64_t pts = av_rescale_q(offset_ns, kNs, m.codec->time_base);
  if (m.last_pts != AV_NOPTS_VALUE && pts <= m.last_pts)
    throw RuntimeFailure(m.path + ": frame at " + std::to_string(offset_ns) + " ns is not after the one before (" +
                             "Matroska keeps milliseconds)",
                         "video");
  if (av_frame_make_writable(m.frame.get()) < 0) throw RuntimeFailure("video: out of memory for a frame");
  for (int r = 0; r < m.height; ++r) {
    std::uint8_t* row = m.frame->data[0] + static_cast<std::ptrdiff_t>(r) * m.frame->linesize[0];
    const std::uint16_t* src = &image.pixels[static_cast<std::size_t>(r) * m.width];
    if (m.bits > 8) {
      for (int c = 0; c < m.width; ++c) {
        row[2 * c] = static_cast<std::uint8_t>(src[c] & 0xff);
        row[2 * c + 1] = static_cast<std::uint8_t>(src[c] >> 8);
      }
    } else {
      for (int c = 0; c < m.width; ++c) row[c] = static_cast<std::uint8_t>(src[c]);
    }
  }
  m.frame->pts = pts;
  m.last_pts = pts;
  if (const int rc = avcodec_send_frame(m.codec.get(), m.frame.get()); rc < 0)
    throw RuntimeFailure(m.path + ": encoding failed (" + avError(rc) + ")", "video");
  m.drain();
}

void VideoWriter::flush() {
  Impl& m = *impl_;
  if (!m.open) return;
  // A null packet flushes the muxer (Matroska: AVFMT_ALLOW_FLUSH ends the cluster).
  if (const int rc = av_write_frame(m.fmt, nullptr); rc < 0)
    throw RuntimeFailure(m.path + ": writing failed (" + avError(rc) + ")", "video");
  avio_flush(m.fmt->pb);
  if (m.fmt->pb->error < 0) throw RuntimeFailure(m.path + ": writing failed (" + avError(m.fmt->pb->error) + ")", "video");
}

void VideoWriter::close() {
  Impl& m = *impl_;
  if (!m.open) return;
  m.open = false;
  avcodec_send_frame(m.codec.get(), nullptr);
  m.drain();
  if (const int rc = av_write_trailer(m.fmt); rc < 0)
    throw RuntimeFailure(m.path + ": cannot finish the file (" + avError(rc) + ")", "video");
  if (const int rc = avio_closep(&m.fmt->pb); rc < 0)
    throw RuntimeFailure(m.path + ": cannot close (" + avError(rc) + ")", "video");
}

}  // namespace carmd::drivers
