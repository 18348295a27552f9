// VTK XML PolyData (.vtp) centerlines: expat for the element tree, zlib for compressed
// arrays (registration/vtk_centerlines.hpp lists what is read).
#include <expat.h>
#include <zlib.h>

#include <array>
#include <bit>
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "registration/vtk_centerlines_internal.hpp"

namespace carmd::vtk_detail {
namespace {

// ---------------------------------------------------------------------------------------------
// XML PolyData (.vtp): a small element tree from expat, then the arrays.

struct XmlNode {
  std::string name;
  std::vector<std::pair<std::string, std::string>> attrs;
  std::string text;
  std::vector<XmlNode> children;

  const std::string* attr(const char* key) const {
    for (const auto& [k, v] : attrs)
      if (k == key) return &v;
    return nullptr;
  }
  std::vector<const XmlNode*> all(const char* child) const {
    std::vector<const XmlNode*> out;
    for (const XmlNode& c : children)
      if (c.name == child) out.push_back(&c);
    return out;
  }
  const XmlNode* first(const char* child) const {
    for (const XmlNode& c : children)
      if (c.name == child) return &c;
    return nullptr;
  }
};

struct TreeBuilder {
  XmlNode root;
  std::vector<XmlNode*> stack;
  bool have_root = false;

  static void onStart(void* self, const XML_Char* name, const XML_Char** atts) {
    auto* b = static_cast<TreeBuilder*>(self);
    XmlNode* node = nullptr;
    if (b->stack.empty()) {
      node = &b->root;
      b->have_root = true;
    } else {
      node = &b->stack.back()->children.emplace_back();
    }
    node->name = name;
    for (int i = 0; atts[i] != nullptr; i += 2) node->attrs.emplace_back(atts[i], atts[i + 1]);
    b->stack.push_back(node);
  }
  static void onEnd(void* self, const XML_Char*) { static_cast<TreeBuilder*>(self)->stack.pop_back(); }
  static void onText(void* self, const XML_Char* s, int len) {
    auto* b = static_cast<TreeBuilder*>(self);
    if (!b->stack.empty() && b->stack.back()->name == "DataArray")
      b->stack.back()->text.append(s, static_cast<std::size_t>(len));
  }
};

XmlNode parseXml(const std::string& path, const std::string& xml) {
  TreeBuilder b;
  XML_Parser p = XML_ParserCreate(nullptr);
  if (p == nullptr) fail(path, "XML", "cannot create the XML parser");
  XML_SetUserData(p, &b);
  XML_SetElementHandler(p, &TreeBuilder::onStart, &TreeBuilder::onEnd);
  XML_SetCharacterDataHandler(p, &TreeBuilder::onText);
  if (xml.size() > static_cast<std::size_t>(std::numeric_limits<int>::max())) {
    XML_ParserFree(p);
    fail(path, "XML", "file too large");
  }
  if (XML_Parse(p, xml.data(), static_cast<int>(xml.size()), 1) == XML_STATUS_ERROR) {
    const std::string why =
        std::string(XML_ErrorString(XML_GetErrorCode(p))) + " at line " + std::to_string(XML_GetCurrentLineNumber(p));
    XML_ParserFree(p);
    fail(path, "XML", "not well-formed: " + why);
  }
  XML_ParserFree(p);
  if (!b.have_root) fail(path, "XML", "no root element");
  return std::move(b.root);
}

// base64 with padding allowed between groups (VTK encodes a header and the data apart).
class Base64Reader {
 public:
  Base64Reader(const std::string& path, const std::string& field, std::string_view text)
      : path_(path), field_(field), t_(text) {}

  // The first n decoded bytes (decoding further as needed).
  const unsigned char* need(std::size_t n) {
    while (out_.size() < n) {
      int vals[4];
      int got = 0, pad = 0;
      while (got < 4) {
        while (i_ < t_.size() && std::isspace(static_cast<unsigned char>(t_[i_]))) ++i_;
        if (i_ >= t_.size() || t_[i_] == '<') {
          if (got == 0)
            fail(path_, field_,
                 "the base64 data ends early (" + str(n) + " bytes needed, " + str(out_.size()) + " there)");
          fail(path_, field_, "the base64 data ends inside a group");
        }
        const char c = t_[i_++];
        int v = -1;
        if (c >= 'A' && c <= 'Z')
          v = c - 'A';
        else if (c >= 'a' && c <= 'z')
          v = c - 'a' + 26;
        else if (c >= '0' && c <= '9')
          v = c - '0' + 52;
        else if (c == '+')
          v = 62;
        else if (c == '/')
          v = 63;
        else if (c == '=' && got >= 2)
          v = 0, ++pad;
        else
          fail(path_, field_, std::string("invalid base64 character '") + c + "'");
        if (pad > 0 && c != '=') fail(path_, field_, "invalid base64 padding");
        vals[got++] = v;
      }
      const std::uint32_t w = (static_cast<std::uint32_t>(vals[0]) << 18) |
                              (static_cast<std::uint32_t>(vals[1]) << 12) | (static_cast<std::uint32_t>(vals[2]) << 6) |
                              static_cast<std::uint32_t>(vals[3]);
      out_.push_back(static_cast<unsigned char>(w >> 16));
      if (pad < 2) out_.push_back(static_cast<unsigned char>(w >> 8));
      if (pad < 1) out_.push_back(static_cast<unsigned char>(w));
    }
    return out_.data();
  }
  // An upper bound of the decoded size, to refuse absurd header values before allocating.
  std::size_t bound() const { return t_.size() / 4 * 3 + 3; }

 private:
  const std::string& path_;
  const std::string& field_;
  std::string_view t_;
  std::size_t i_ = 0;
  std::vector<unsigned char> out_;
};

// Bytes of one binary DataArray: raw (appended raw) or base64 (inline binary, appended base64).
class ByteSource {
 public:
  ByteSource(const std::string& path, const std::string& field, std::string_view bytes, bool base64)
      : path_(path), field_(field), raw_(bytes), b64_(path, field, bytes), base64_(base64) {}
  const unsigned char* need(std::size_t n) {
    if (base64_) return b64_.need(n);
    if (raw_.size() < n)
      fail(path_, field_, "the appended data ends early (" + str(n) + " bytes needed, " + str(raw_.size()) + " there)");
    return reinterpret_cast<const unsigned char*>(raw_.data());
  }
  std::size_t bound() const { return base64_ ? b64_.bound() : raw_.size(); }

 private:
  const std::string& path_;
  const std::string& field_;
  std::string_view raw_;
  Base64Reader b64_;
  bool base64_;
};

class XmlReader {
 public:
  XmlReader(const std::string& path, const std::string& data) : path_(path), d_(data) {}

  RawCenterlines parse() {
    // The appended section is raw bytes, not XML: only what comes before it goes to expat,
    // with the AppendedData element closed and the document ended.
    std::string xml;
    const std::size_t app = d_.find("<AppendedData");
    if (app != std::string::npos) {
      const std::size_t gt = d_.find('>', app);
      if (gt == std::string::npos) fail(path_, "AppendedData", "the element's tag does not end");
      const bool empty_tag = d_[gt - 1] == '/';
      xml = d_.substr(0, empty_tag ? gt - 1 : gt) + "/></VTKFile>";
      if (!empty_tag) {
        const std::size_t underscore = d_.find('_', gt + 1);
        if (underscore == std::string::npos) fail(path_, "AppendedData", "no '_' marks the start of the data");
        appended_ = std::string_view(d_).substr(underscore + 1);
      }
    } else {
      xml = d_;
    }
    const XmlNode root = parseXml(path_, xml);
    if (root.name != "VTKFile") fail(path_, "VTKFile", "the root element is <" + root.name + ">, not <VTKFile>");
    const std::string* type = root.attr("type");
    if (type == nullptr || *type != "PolyData")
      fail(path_, "VTKFile type", "must be PolyData, not '" + (type ? *type : std::string("(missing)")) + "'");
    if (const std::string* bo = root.attr("byte_order")) {
      if (*bo == "BigEndian")
        big_endian_ = true;
      else if (*bo != "LittleEndian")
        fail(path_, "VTKFile byte_order", "must be LittleEndian or BigEndian, not '" + *bo + "'");
    }
    if (const std::string* ht = root.attr("header_type")) {
      if (*ht == "UInt64")
        header_size_ = 8;
      else if (*ht != "UInt32")
        fail(path_, "VTKFile header_type", "must be UInt32 or UInt64, not '" + *ht + "'");
    }
    if (const std::string* c = root.attr("compressor"); c != nullptr && !c->empty()) {
      if (*c != "vtkZLibDataCompressor")
        fail(path_, "VTKFile compressor", "unsupported '" + *c + "' (only vtkZLibDataCompressor)");
      zlib_ = true;
    }
    if (const XmlNode* ad = root.first("AppendedData")) {
      const std::string* enc = ad->attr("encoding");
      if (enc == nullptr || *enc == "base64")
        appended_base64_ = true;
      else if (*enc != "raw")
        fail(path_, "AppendedData encoding", "must be raw or base64, not '" + *enc + "'");
    }
    const XmlNode* poly = root.first("PolyData");
    if (poly == nullptr) fail(path_, "PolyData", "missing");
    const auto pieces = poly->all("Piece");
    if (pieces.empty()) fail(path_, "Piece", "missing");

    RawCenterlines raw;
    raw.lines_field = "Lines";
    std::string radius_name;
    for (std::size_t pi = 0; pi < pieces.size(); ++pi) {
      const XmlNode& piece = *pieces[pi];
      const std::string at = pieces.size() > 1 ? "Piece[" + str(pi) + "] " : "";
      const std::size_t np = countAttr(piece, "NumberOfPoints", at + "Piece NumberOfPoints", true);
      const std::size_t nl = countAttr(piece, "NumberOfLines", at + "Piece NumberOfLines", false);
      const std::size_t base = raw.points.size();

      const XmlNode* pts = piece.first("Points");
      const XmlNode* pda = pts ? pts->first("DataArray") : nullptr;
      if (pda == nullptr) fail(path_, at + "Points", "missing (a <Points> element with a DataArray)");
      if (components(*pda, at + "Points") != 3) fail(path_, at + "Points NumberOfComponents", "must be 3");
      const std::vector<double> xyz = readDataArray(*pda, at + "Points", 3 * np);
      for (std::size_t i = 0; i < np; ++i) {
        raw.points.emplace_back(xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]);
        if (!raw.points.back().allFinite()) fail(path_, at + "Points[" + str(i) + "]", "coordinates must be finite");
      }

      if (const XmlNode* lines = piece.first("Lines"); lines != nullptr && nl > 0) {
        const XmlNode* conn = named(*lines, "connectivity");
        const XmlNode* off = named(*lines, "offsets");
        if (conn == nullptr) fail(path_, at + "Lines connectivity", "missing");
        if (off == nullptr) fail(path_, at + "Lines offsets", "missing");
        const std::vector<double> o = readDataArray(*off, at + "Lines offsets", nl);
        const std::vector<double> c = readDataArray(*conn, at + "Lines connectivity", std::nullopt);
        std::int64_t prev = 0;
        for (std::size_t l = 0; l < nl; ++l) {
          const std::string f = at + "Lines offsets[" + str(l) + "]";
          if (!isIndex(o[l]) || o[l] < static_cast<double>(prev) || o[l] > static_cast<double>(c.size()))
            fail(path_, f,
                 "offset " + number(o[l]) + " must be an integer from " + std::to_string(prev) +
                     " to the connectivity size " + str(c.size()));
          const auto e = static_cast<std::int64_t>(o[l]);
          std::vector<std::int64_t> line;
          for (std::int64_t k = prev; k < e; ++k) {
            const double v = c[static_cast<std::size_t>(k)];
            if (!isIndex(v) || v < 0 || v >= static_cast<double>(np))
              fail(path_, at + "Lines connectivity[" + std::to_string(k) + "]",
                   "point index " + number(v) + " out of range 0.." + std::to_string(static_cast<long long>(np) - 1));
            line.push_back(static_cast<std::int64_t>(v) + static_cast<std::int64_t>(base));
          }
          raw.lines.push_back(std::move(line));
          prev = e;
        }
        if (static_cast<std::size_t>(prev) != c.size())
          fail(path_, at + "Lines offsets",
               "the last offset " + std::to_string(prev) + " does not match the " + str(c.size()) +
                   " connectivity entries");
      } else if (nl > 0) {
        fail(path_, at + "Lines", "missing while NumberOfLines is " + str(nl));
      }

      // The radius: the best-named one-component PointData array (chosen in the first piece).
      const XmlNode* pd = piece.first("PointData");
      const XmlNode* best = nullptr;
      if (pi == 0) {
        int best_rank = std::numeric_limits<int>::max();
        if (pd != nullptr)
          for (const XmlNode* a : pd->all("DataArray")) {
            const std::string* name = a->attr("Name");
            if (name == nullptr) continue;
            const int rank = radiusRank(*name);
            if (rank >= 0 && rank < best_rank && components(*a, "PointData " + *name) == 1) {
              best_rank = rank;
              best = a;
              radius_name = *name;
            }
          }
      } else if (!radius_name.empty()) {
        best = pd ? named(*pd, radius_name.c_str()) : nullptr;
        if (best == nullptr)
          fail(path_, at + "PointData " + radius_name, "missing in this piece (the first piece has it)");
      }
      if (best != nullptr) {
        const std::string f = at + "PointData " + radius_name;
        const std::vector<double> r = readDataArray(*best, f, np);
        checkRadii(path_, f, r);
        raw.radii.insert(raw.radii.end(), r.begin(), r.end());
      }
    }
    if (raw.points.empty()) fail(path_, "Piece NumberOfPoints", "no points");
    raw.radius_array = radius_name;
    return raw;
  }

 private:
  std::size_t countAttr(const XmlNode& n, const char* key, const std::string& field, bool required) {
    const std::string* v = n.attr(key);
    if (v == nullptr) {
      if (required) fail(path_, field, "missing");
      return 0;
    }
    const auto x = parseNumber(*v);
    if (!x || !isIndex(*x) || *x < 0 || *x > 1e12) fail(path_, field, "'" + *v + "' is not a count");
    return static_cast<std::size_t>(*x);
  }
  std::size_t components(const XmlNode& a, const std::string& field) {
    const std::size_t c =
        a.attr("NumberOfComponents") ? countAttr(a, "NumberOfComponents", field + " NumberOfComponents", true) : 1;
    if (c == 0) fail(path_, field + " NumberOfComponents", "must be at least 1");
    return c;
  }
  static const XmlNode* named(const XmlNode& parent, const char* name) {
    for (const XmlNode* a : parent.all("DataArray"))
      if (const std::string* n = a->attr("Name"); n != nullptr && *n == name) return a;
    return nullptr;
  }

  ScalarType typeOf(const XmlNode& a, const std::string& field) {
    const std::string* t = a.attr("type");
    if (t == nullptr) fail(path_, field + " type", "missing");
    static const std::map<std::string, ScalarType> types = {
        {"Int8", {1, Kind::Int}},     {"UInt8", {1, Kind::UInt}},  {"Int16", {2, Kind::Int}},
        {"UInt16", {2, Kind::UInt}},  {"Int32", {4, Kind::Int}},   {"UInt32", {4, Kind::UInt}},
        {"Int64", {8, Kind::Int}},    {"UInt64", {8, Kind::UInt}}, {"Float32", {4, Kind::Float}},
        {"Float64", {8, Kind::Float}}};
    const auto it = types.find(*t);
    if (it == types.end()) fail(path_, field + " type", "unsupported '" + *t + "'");
    return it->second;
  }

  std::uint64_t headerWord(const unsigned char* p) const {
    return static_cast<std::uint64_t>(decodeScalar(p, {header_size_, Kind::UInt}, big_endian_));
  }

  // The values of a DataArray; `expected`: how many there must be (nullopt: any number).
  std::vector<double> readDataArray(const XmlNode& a, const std::string& field, std::optional<std::size_t> expected) {
    const ScalarType st = typeOf(a, field);
    const std::string* fmt = a.attr("format");
    if (fmt == nullptr) fail(path_, field + " format", "missing");
    std::vector<double> v;
    if (*fmt == "ascii") {
      std::istringstream in(a.text);
      std::string tok;
      while (in >> tok) {
        const auto x = parseNumber(tok);
        if (!x) fail(path_, field, "'" + tok + "' is not a number");
        v.push_back(*x);
      }
      if (expected && v.size() != *expected)
        fail(path_, field, "has " + str(v.size()) + " values, " + str(*expected) + " expected");
      return v;
    }
    std::string_view bytes;
    bool base64 = true;
    if (*fmt == "binary") {
      bytes = a.text;
    } else if (*fmt == "appended") {
      if (!appended_) fail(path_, field + " format", "appended, but the file has no AppendedData section");
      const std::size_t off = countAttr(a, "offset", field + " offset", true);
      if (off > appended_->size()) fail(path_, field + " offset", str(off) + " is past the end of the appended data");
      bytes = appended_->substr(off);
      base64 = appended_base64_;
    } else {
      fail(path_, field + " format", "must be ascii, binary or appended, not '" + *fmt + "'");
    }

    ByteSource src(path_, field, bytes, base64);
    const auto hs = static_cast<std::size_t>(header_size_);
    std::vector<unsigned char> data;
    if (!zlib_) {
      const std::uint64_t n = headerWord(src.need(hs));
      if (n > src.bound())
        fail(path_, field, "the header says " + std::to_string(n) + " bytes, more than the data holds");
      const unsigned char* p = src.need(hs + static_cast<std::size_t>(n));
      data.assign(p + hs, p + hs + n);
    } else {
      // Header: number of blocks, block size, size of the last block (0: a full one), then the
      // compressed size of each block; then the zlib streams, one per block.
      const unsigned char* h = src.need(3 * hs);
      const std::uint64_t nb = headerWord(h), bs = headerWord(h + hs), last = headerWord(h + 2 * hs);
      if (nb > src.bound() / hs)
        fail(path_, field, "the compression header says " + std::to_string(nb) + " blocks, more than the data holds");
      h = src.need((3 + nb) * hs);
      std::vector<std::uint64_t> csize(nb);
      std::uint64_t ctotal = 0;
      for (std::size_t b = 0; b < nb; ++b) {
        csize[b] = headerWord(h + (3 + b) * hs);
        ctotal += csize[b];
        if (ctotal > src.bound()) fail(path_, field, "the compressed block sizes exceed the data");
      }
      const std::uint64_t total = nb == 0 ? 0 : (nb - 1) * bs + (last != 0 ? last : bs);
      if (last > bs) fail(path_, field, "the last block size exceeds the block size");
      if (expected && total != *expected * static_cast<std::uint64_t>(st.size))
        fail(path_, field,
             "holds " + std::to_string(total) + " bytes, " + str(*expected * static_cast<std::size_t>(st.size)) +
                 " expected (" + str(*expected) + " values of " + std::to_string(st.size) + " bytes)");
      if (total > 1100 * ctotal + 1024)  // zlib cannot compress beyond about 1032:1
        fail(path_, field, "the compression header's sizes are implausible");
      const std::size_t start = (3 + nb) * hs;
      const unsigned char* c = src.need(start + static_cast<std::size_t>(ctotal)) + start;
      data.resize(static_cast<std::size_t>(total));
      std::size_t in_at = 0, out_at = 0;
      for (std::size_t b = 0; b < nb; ++b) {
        const std::uint64_t want = (b + 1 == nb && last != 0) ? last : bs;
        uLongf got = static_cast<uLongf>(want);
        const int rc = uncompress(data.data() + out_at, &got, c + in_at, static_cast<uLong>(csize[b]));
        if (rc != Z_OK || got != want)
          fail(path_, field,
               "zlib block " + str(b) + " of " + std::to_string(nb) + " is corrupt (" +
                   (rc != Z_OK ? std::string(zError(rc)) : "wrong size " + std::to_string(got)) + ")");
        in_at += static_cast<std::size_t>(csize[b]);
        out_at += static_cast<std::size_t>(want);
      }
    }
    const auto size = static_cast<std::size_t>(st.size);
    if (data.size() % size != 0)
      fail(path_, field, "holds " + str(data.size()) + " bytes, not a whole number of " + str(size) + "-byte values");
    const std::size_t n = data.size() / size;
    if (expected && n != *expected) fail(path_, field, "has " + str(n) + " values, " + str(*expected) + " expected");
    v.reserve(n);
    for (std::size_t i = 0; i < n; ++i) v.push_back(decodeScalar(data.data() + i * size, st, big_endian_));
    return v;
  }

  const std::string& path_;
  const std::string& d_;
  std::optional<std::string_view> appended_;
  bool appended_base64_ = false;
  bool big_endian_ = false;
  bool zlib_ = false;
  int header_size_ = 4;
};

}  // namespace

RawCenterlines readXmlVtp(const std::string& path, const std::string& data) { return XmlReader(path, data).parse(); }

}  // namespace carmd::vtk_detail
