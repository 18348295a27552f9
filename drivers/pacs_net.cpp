#include "drivers/pacs_net.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>
#include <dcmtk/config/osconfig.h>  // first of DCMTK's headers
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <dcmtk/dcmdata/dcxfer.h>
#include <dcmtk/dcmnet/diutil.h>
#include <dcmtk/dcmnet/scp.h>
#include <dcmtk/dcmnet/scu.h>
#include <dcmtk/dcmtls/tlslayer.h>
#include <dcmtk/oflog/appender.h>
#include <dcmtk/oflog/oflog.h>
#include <dcmtk/oflog/spi/logevent.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <charconv>
#include <memory>
#include <mutex>
#include <set>
#include <system_error>

#include "core/secret_file.hpp"
#include "drivers/dicom_pixels.hpp"

namespace carmd::drivers {
namespace fs = std::filesystem;

std::string PacsPeer::str() const { return aet + "@" + host + ":" + std::to_string(port); }

void checkAeTitle(const std::string& aet, const std::string& what) {
  const bool bad_char = std::any_of(aet.begin(), aet.end(), [](char c) {
    return c == '\\' || static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) > 0x7e;
  });
  if (aet.empty() || aet.size() > 16 || bad_char || aet.find_first_not_of(' ') == std::string::npos)
    throw InputError(what + ": AE title \"" + aet + "\" must be 1 to 16 printable characters, no backslash", "pacs");
}

PacsPeer parsePacsPeer(const std::string& text, const std::string& what) {
  const auto at = text.find('@');
  const auto colon = text.rfind(':');
  if (at == std::string::npos || colon == std::string::npos || colon < at || at == 0 || colon == at + 1)
    throw InputError(what + ": \"" + text + "\" is not AET@HOST:PORT", "pacs");
  PacsPeer p;
  p.aet = text.substr(0, at);
  p.host = text.substr(at + 1, colon - at - 1);
  const std::string port = text.substr(colon + 1);
  const auto [end, ec] = std::from_chars(port.data(), port.data() + port.size(), p.port);
  if (ec != std::errc{} || end != port.data() + port.size() || p.port < 1 || p.port > 65535)
    throw InputError(what + ": \"" + text + "\": port must be 1..65535", "pacs");
  checkAeTitle(p.aet, what);
  return p;
}

namespace {

const char* const kUncompressed[] = {UID_LittleEndianExplicitTransferSyntax, UID_LittleEndianImplicitTransferSyntax};

// The transfer syntaxes carmd receives in, most wanted first: lossless compressed
// (kept as they came), uncompressed, then lossy (only when nothing else is offered).
const char* const kReceivable[] = {
    UID_JPEGProcess14SV1TransferSyntax,  UID_JPEGProcess14TransferSyntax, UID_JPEGLSLosslessTransferSyntax,
    UID_JPEG2000LosslessOnlyTransferSyntax, UID_RLELosslessTransferSyntax,
    UID_LittleEndianExplicitTransferSyntax, UID_LittleEndianImplicitTransferSyntax,
    UID_BigEndianExplicitTransferSyntax, UID_DeflatedExplicitVRLittleEndianTransferSyntax,
    UID_JPEGProcess1TransferSyntax,      UID_JPEGProcess2_4TransferSyntax, UID_JPEGLSLossyTransferSyntax,
    UID_JPEG2000TransferSyntax};

// The image classes a fetch is most likely for: offered once per transfer syntax,
// so the PACS can send each object as it holds it (no transcoding).
const char* const kFetchImageClasses[] = {
    UID_XRayAngiographicImageStorage, UID_EnhancedXAImageStorage, UID_XRayRadiofluoroscopicImageStorage,
    UID_CTImageStorage, UID_EnhancedCTImageStorage, UID_MRImageStorage, UID_EnhancedMRImageStorage,
    UID_SecondaryCaptureImageStorage, UID_MultiframeTrueColorSecondaryCaptureImageStorage,
    UID_MultiframeGrayscaleByteSecondaryCaptureImageStorage, UID_MultiframeGrayscaleWordSecondaryCaptureImageStorage};

OFList<OFString> xferList(std::initializer_list<const char*> uids) {
  OFList<OFString> l;
  for (const char* u : uids) l.push_back(u);
  return l;
}

template <std::size_t N>
OFList<OFString> xferList(const char* const (&uids)[N]) {
  OFList<OFString> l;
  for (const char* u : uids) l.push_back(u);
  return l;
}

std::string statusText(Uint16 status, const char* (*describe)(Uint16)) {
  char hex[8];
  std::snprintf(hex, sizeof hex, "0x%04X", status);
  return std::string(hex) + " (" + describe(status) + ")";
}

bool validUid(const std::string& uid) {
  return !uid.empty() && uid.size() <= 64 && uid.find_first_not_of("0123456789.") == std::string::npos &&
         uid.front() != '.' && uid.back() != '.';
}

// DCMTK's network layer notes every association step at INFO; carmd logs its own.
// Associations DcmSCP could not receive (it logs why and goes on listening): a TLS
// handshake that failed, a connection closed before its request.
std::atomic<std::uint64_t> g_unreceived_associations{0};

// DCMTK's network log (warnings and errors) into carmd's, instead of its own lines
// on stderr; what the listener counts is taken from it.
class DcmnetToSpdlog : public dcmtk::log4cplus::Appender {
 public:
  ~DcmnetToSpdlog() override { destructorImpl(); }
  void close() override {}

 protected:
  void append(const dcmtk::log4cplus::spi::InternalLoggingEvent& event) override {
    const std::string message = event.getMessage().c_str();
    static constexpr std::string_view kUnreceived = "Could not receive association request: ";
    if (message.starts_with(kUnreceived)) {
      ++g_unreceived_associations;
      spdlog::warn("pacs listen: association refused: {}", message.substr(kUnreceived.size()));
    } else if (event.getLogLevel() >= OFLogger::ERROR_LOG_LEVEL) {
      spdlog::error("DICOM network: {}", message);
    } else {
      spdlog::warn("DICOM network: {}", message);
    }
  }
};

void quietDcmnet() {
  static std::once_flag once;
  std::call_once(once, [] {
    OFLogger log = OFLog::getLogger("dcmtk.dcmnet");
    log.setLogLevel(OFLogger::WARN_LOG_LEVEL);
    log.addAppender(dcmtk::log4cplus::SharedAppenderPtr(new DcmnetToSpdlog));
    log.setAdditivity(false);  // not also DCMTK's console appender
  });
}

void configure(DcmSCU& scu, const PacsPeer& peer, const PacsSession& s) {
  quietDcmnet();
  scu.setAETitle(s.calling_aet.c_str());
  scu.setPeerAETitle(peer.aet.c_str());
  scu.setPeerHostName(peer.host.c_str());
  scu.setPeerPort(static_cast<Uint16>(peer.port));
  scu.setACSETimeout(static_cast<Uint32>(s.timeout_s));
  scu.setDIMSETimeout(static_cast<Uint32>(s.timeout_s));
  scu.setDIMSEBlockingMode(DIMSE_NONBLOCKING);
  scu.setConnectionTimeout(s.timeout_s);
}

// Opens the association or throws PacsError naming the peer and why.
void connect(DcmSCU& scu, const PacsPeer& peer) {
  OFCondition c = scu.initNetwork();
  if (c.bad()) throw PacsError("cannot set up the DICOM network: " + std::string(c.text()));
  c = scu.negotiateAssociation();
  if (c.bad()) throw PacsError(peer.str() + ": association failed: " + std::string(c.text()));
}

// Writes the dataset as out_dir/<SOPInstanceUID>.dcm in the transfer syntax it came
// in (atomically: a temporary file renamed). Returns the path, or "" with `why`.
fs::path saveObject(DcmDataset& dataset, const fs::path& out_dir, std::string& why) {
  OFString uid;
  dataset.findAndGetOFString(DCM_SOPInstanceUID, uid);
  if (!validUid(uid.c_str())) {
    why = "SOP Instance UID \"" + std::string(uid.c_str()) + "\" is not a valid UID";
    return {};
  }
  const E_TransferSyntax xfer = dataset.getOriginalXfer();
  DcmFileFormat file(&dataset);
  const fs::path path = out_dir / (std::string(uid.c_str()) + ".dcm");
  const fs::path tmp = out_dir / ("." + std::string(uid.c_str()) + ".dcm.part");
  const OFCondition c = file.saveFile(tmp.c_str(), xfer == EXS_Unknown ? EXS_LittleEndianExplicit : xfer);
  if (c.bad()) {
    why = tmp.string() + ": " + c.text();
    std::error_code ec;
    fs::remove(tmp, ec);
    return {};
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) {
    why = path.string() + ": " + ec.message();
    fs::remove(tmp, ec);
    return {};
  }
  return path;
}

// The SCU of a fetch: C-FIND and C-GET on one association, the C-GET's C-STORE
// sub-operations received (SCP role) into out_dir.
class FetchScu : public DcmSCU {
 public:
  explicit FetchScu(fs::path out_dir) : out_dir_(std::move(out_dir)) {}
  std::vector<fs::path> files;
  std::vector<std::string> errors;

 protected:
  OFCondition handleSTORERequest(const T_ASC_PresentationContextID, DcmDataset* incoming, OFBool& continue_session,
                                 Uint16& status) override {
    continue_session = OFTrue;
    std::unique_ptr<DcmDataset> owned(incoming);  // ours to delete
    if (!incoming) {
      status = STATUS_STORE_Error_CannotUnderstand;
      return DIMSE_NULLKEY;
    }
    std::string why;
    const fs::path path = saveObject(*incoming, out_dir_, why);
    if (path.empty()) {
      errors.push_back(why);
      status = STATUS_STORE_Refused_OutOfResources;
      return EC_Normal;
    }
    files.push_back(path);
    status = STATUS_Success;
    return EC_Normal;
  }

 private:
  fs::path out_dir_;
};

}  // namespace

void pacsEcho(const PacsPeer& peer, const PacsSession& session) {
  DcmSCU scu;
  configure(scu, peer, session);
  scu.addPresentationContext(UID_VerificationSOPClass, xferList(kUncompressed));
  connect(scu, peer);
  const T_ASC_PresentationContextID id = scu.findAnyPresentationContextID(UID_VerificationSOPClass, "");
  const OFCondition c = id == 0 ? DIMSE_NOVALIDPRESENTATIONCONTEXTID : scu.sendECHORequest(id);
  scu.closeAssociation(DCMSCU_RELEASE_ASSOCIATION);
  if (c.bad()) throw PacsError(peer.str() + ": C-ECHO failed: " + std::string(c.text()));
}

std::vector<std::string> pacsStore(const PacsPeer& peer, const PacsSession& session,
                                   const std::vector<fs::path>& files) {
  registerDicomDecoders();
  struct Item {
    fs::path path;
    std::unique_ptr<DcmFileFormat> file;
    std::string sop_class, sop_instance, xfer;
  };
  std::vector<Item> items;
  std::set<std::pair<std::string, std::string>> offered;
  DcmSCU scu;
  configure(scu, peer, session);
  for (const fs::path& path : files) {
    // The header only, for now: each file is read whole when it is sent.
    Item it{path, std::make_unique<DcmFileFormat>(), {}, {}, {}};
    const OFCondition c = it.file->loadFileUntilTag(path.c_str(), EXS_Unknown, EGL_noChange, DCM_MaxReadLength,
                                                    ERM_autoDetect, DCM_PixelData);
    if (c.bad()) throw InputError(path.string() + ": not a readable DICOM file: " + c.text(), "pacs");
    DcmDataset& ds = *it.file->getDataset();
    OFString cls, inst;
    if (ds.findAndGetOFString(DCM_SOPClassUID, cls).bad() || ds.findAndGetOFString(DCM_SOPInstanceUID, inst).bad())
      throw InputError(path.string() + ": no SOP Class UID or SOP Instance UID", "pacs");
    it.sop_class = cls.c_str();
    it.sop_instance = inst.c_str();
    it.xfer = DcmXfer(ds.getOriginalXfer()).getXferID();
    // The file's own transfer syntax, and uncompressed as the fallback.
    if (offered.emplace(it.sop_class, it.xfer).second)
      scu.addPresentationContext(it.sop_class.c_str(), xferList({it.xfer.c_str()}));
    if (offered.emplace(it.sop_class, "uncompressed").second)
      scu.addPresentationContext(it.sop_class.c_str(), xferList(kUncompressed));
    items.push_back(std::move(it));
  }
  connect(scu, peer);
  std::vector<std::string> stored;
  for (Item& it : items) {
    T_ASC_PresentationContextID id = scu.findPresentationContextID(it.sop_class.c_str(), it.xfer.c_str());
    if (id == 0) id = scu.findAnyPresentationContextID(it.sop_class.c_str(), "");
    if (id == 0) {
      scu.closeAssociation(DCMSCU_RELEASE_ASSOCIATION);
      throw PacsError(peer.str() + ": refused the SOP class " + it.sop_class + " of " + it.path.string() +
                      " (no presentation context accepted)");
    }
    if (const OFCondition l = it.file->loadFile(it.path.c_str()); l.bad()) {
      scu.closeAssociation(DCMSCU_RELEASE_ASSOCIATION);
      throw InputError(it.path.string() + ": not a readable DICOM file: " + l.text(), "pacs");
    }
    Uint16 status = 0;
    const OFCondition c = scu.sendSTORERequest(id, "", it.file->getDataset(), status);
    if (c.bad()) {
      scu.closeAssociation(DCMSCU_ABORT_ASSOCIATION);
      throw PacsError(peer.str() + ": C-STORE of " + it.path.string() + " failed: " + c.text());
    }
    if (status != STATUS_Success && (status & 0xf000) != 0xb000) {
      scu.closeAssociation(DCMSCU_RELEASE_ASSOCIATION);
      throw PacsError(peer.str() + ": C-STORE of " + it.path.string() + " refused, DIMSE status " +
                      statusText(status, DU_cstoreStatusString));
    }
    if (status != STATUS_Success)
      spdlog::warn("pacs: {} stored {} with a warning, DIMSE status {}", peer.str(), it.path.string(),
                   statusText(status, DU_cstoreStatusString));
    stored.push_back(it.sop_instance);
    it.file.reset();  // one object in memory at a time
  }
  scu.closeAssociation(DCMSCU_RELEASE_ASSOCIATION);
  return stored;
}

FetchResult pacsFetch(const PacsPeer& peer, const PacsSession& session, const FetchQuery& query,
                      const fs::path& out_dir) {
  if (query.study_uid.empty() == query.patient_id.empty())
    throw InputError("fetch: give a study (--study UID) or a patient (--patient ID)", "pacs");
  if (query.patient_id.find_first_of("*?\\") != std::string::npos)
    throw InputError("fetch: --patient " + query.patient_id +
                     ": a patient ID is matched exactly (no * ? or \\: they would fetch other patients' studies)",
                     "pacs");
  if (!query.study_uid.empty() && !validUid(query.study_uid))
    throw InputError("fetch: --study \"" + query.study_uid + "\" is not a valid UID", "pacs");
  std::error_code ec;
  fs::create_directories(out_dir, ec);
  if (ec) throw InputError(out_dir.string() + ": cannot create: " + ec.message(), "pacs");

  FetchScu scu(out_dir);
  configure(scu, peer, session);
  scu.addPresentationContext(UID_FINDStudyRootQueryRetrieveInformationModel, xferList(kUncompressed));
  scu.addPresentationContext(UID_GETStudyRootQueryRetrieveInformationModel, xferList(kUncompressed));
  // Storage contexts in the SCP role for the C-GET's sub-operations: the usual image
  // classes once per transfer syntax, then the other storage classes uncompressed, up
  // to the 128 contexts an association may have.
  std::set<std::string> classes;
  int contexts = 2;
  for (const char* cls : kFetchImageClasses) {
    classes.insert(cls);
    for (const char* xfer : kReceivable) {
      const std::string x = xfer;
      if (x == UID_LittleEndianImplicitTransferSyntax || x == UID_BigEndianExplicitTransferSyntax ||
          x == UID_DeflatedExplicitVRLittleEndianTransferSyntax)
        continue;  // uncompressed: explicit and implicit little endian, in one context
      scu.addPresentationContext(cls, x == UID_LittleEndianExplicitTransferSyntax ? xferList(kUncompressed)
                                                                                  : xferList({xfer}),
                                 ASC_SC_ROLE_SCP);
      ++contexts;  // 10 per class: 112 with the two Q/R contexts
    }
  }
  for (int i = 0; i < numberOfDcmLongSCUStorageSOPClassUIDs && contexts < 128; ++i) {
    if (!classes.insert(dcmLongSCUStorageSOPClassUIDs[i]).second) continue;
    scu.addPresentationContext(dcmLongSCUStorageSOPClassUIDs[i], xferList(kUncompressed), ASC_SC_ROLE_SCP);
    ++contexts;
  }
  connect(scu, peer);

  FetchResult result;
  const std::string asked = query.study_uid.empty() ? "patient " + query.patient_id : "study " + query.study_uid;
  {
    const T_ASC_PresentationContextID id =
        scu.findAnyPresentationContextID(UID_FINDStudyRootQueryRetrieveInformationModel, "");
    if (id == 0) throw PacsError(peer.str() + ": refused study-root C-FIND");
    DcmDataset keys;
    keys.putAndInsertString(DCM_QueryRetrieveLevel, "STUDY");
    keys.putAndInsertString(DCM_StudyInstanceUID, query.study_uid.c_str());
    keys.putAndInsertString(DCM_PatientID, query.patient_id.c_str());
    keys.putAndInsertString(DCM_PatientName, "");
    keys.putAndInsertString(DCM_StudyDate, "");
    OFList<QRResponse*> responses;
    const OFCondition c = scu.sendFINDRequest(id, &keys, &responses);
    Uint16 final_status = 0;
    for (QRResponse* r : responses) {
      OFString uid;
      if (r->m_dataset && r->m_dataset->findAndGetOFString(DCM_StudyInstanceUID, uid).good() && !uid.empty())
        result.studies.emplace_back(uid.c_str());
      final_status = r->m_status;
      delete r;
    }
    if (c.bad()) throw PacsError(peer.str() + ": C-FIND for " + asked + " failed: " + c.text());
    if (final_status != STATUS_Success)
      throw PacsError(peer.str() + ": C-FIND for " + asked + " failed, DIMSE status " +
                      statusText(final_status, DU_cfindStatusString));
  }
  if (result.studies.empty()) {
    scu.closeAssociation(DCMSCU_RELEASE_ASSOCIATION);
    throw PacsNotFound(peer.str() + " has no " + asked);
  }
  const T_ASC_PresentationContextID get_id =
      scu.findAnyPresentationContextID(UID_GETStudyRootQueryRetrieveInformationModel, "");
  if (get_id == 0) throw PacsError(peer.str() + ": refused study-root C-GET");
  for (const std::string& study : result.studies) {
    DcmDataset keys;
    keys.putAndInsertString(DCM_QueryRetrieveLevel, "STUDY");
    keys.putAndInsertString(DCM_StudyInstanceUID, study.c_str());
    OFList<RetrieveResponse*> responses;
    const OFCondition c = scu.sendCGETRequest(get_id, &keys, &responses);
    Uint16 final_status = 0;
    unsigned failed = 0, completed = 0;
    for (RetrieveResponse* r : responses) {
      final_status = r->m_status;
      failed = r->m_numberOfFailedSubops;
      completed = r->m_numberOfCompletedSubops;
      delete r;
    }
    if (c.bad()) throw PacsError(peer.str() + ": C-GET of study " + study + " failed: " + c.text());
    std::string detail;
    for (const std::string& e : scu.errors) detail += "; " + e;
    if (final_status != STATUS_Success || failed > 0)
      throw PacsError(peer.str() + ": C-GET of study " + study + ": " + std::to_string(completed) + " objects received, " +
                      std::to_string(failed) + " failed, DIMSE status " +
                      statusText(final_status, DU_cgetStatusString) + detail);
    spdlog::info("pacs: study {}: {} objects from {}", study, completed, peer.str());
  }
  scu.closeAssociation(DCMSCU_RELEASE_ASSOCIATION);
  result.files = scu.files;
  return result;
}

std::string receivedObjectProblem(DcmDataset& ds, const std::string& command_sop_class,
                                  const std::string& command_sop_instance) {
  OFString cls, inst;
  ds.findAndGetOFString(DCM_SOPClassUID, cls);
  ds.findAndGetOFString(DCM_SOPInstanceUID, inst);
  if (cls.empty()) return "no SOP Class UID";
  if (!validUid(inst.c_str())) return "SOP Instance UID \"" + std::string(inst.c_str()) + "\" is not a valid UID";
  if (cls != command_sop_class.c_str())
    return "SOP Class UID " + std::string(cls.c_str()) + " differs from the command's " + command_sop_class;
  if (inst != command_sop_instance.c_str())
    return "SOP Instance UID " + std::string(inst.c_str()) + " differs from the command's " +
           command_sop_instance;
  DcmElement* pixels = nullptr;
  if (ds.findAndGetElement(DCM_PixelData, pixels).good() && !DcmXfer(ds.getOriginalXfer()).isEncapsulated()) {
    Uint16 rows = 0, cols = 0, spp = 1, bits = 0;
    Sint32 frames = 1;
    ds.findAndGetUint16(DCM_Rows, rows);
    ds.findAndGetUint16(DCM_Columns, cols);
    ds.findAndGetUint16(DCM_SamplesPerPixel, spp);
    ds.findAndGetUint16(DCM_BitsAllocated, bits);
    if (ds.findAndGetSint32(DCM_NumberOfFrames, frames).bad() || frames < 1) frames = 1;
    if (rows == 0 || cols == 0 || bits == 0) return "pixel data without Rows, Columns or Bits Allocated";
    const std::uint64_t need =
        (std::uint64_t{rows} * cols * spp * static_cast<std::uint64_t>(frames) * bits + 7) / 8;
    if (pixels->getLength() < need)
      return "Pixel Data holds " + std::to_string(pixels->getLength()) + " bytes; " + std::to_string(rows) + "x" +
             std::to_string(cols) + "x" + std::to_string(spp) + " samples x " + std::to_string(frames) +
             " frames at " + std::to_string(bits) + " bits need " + std::to_string(need);
  }
  return {};
}

namespace {

bool isLoopback(const std::string& host) {
  in_addr a4{};
  if (inet_pton(AF_INET, host.c_str(), &a4) == 1) return (ntohl(a4.s_addr) >> 24) == 127;
  in6_addr a6{};
  if (inet_pton(AF_INET6, host.c_str(), &a6) == 1)
    return IN6_IS_ADDR_LOOPBACK(&a6) ||
           (IN6_IS_ADDR_V4MAPPED(&a6) && a6.s6_addr[12] == 127);
  return host == "localhost";
}

std::string malformation(const T_DIMSE_C_StoreRQ& req, DcmDataset& ds) {
  return receivedObjectProblem(ds, req.AffectedSOPClassUID, req.AffectedSOPInstanceUID);
}

// DcmSCP (DCMTK 3.6.7) binds every interface and takes no bind address. For a
// loopback-only listener it listens on a spare port first; then a socket bound to
// 127.0.0.1 on the asked port takes that descriptor's place (dup2), before DCMTK
// accepts anything, so the only socket listening is the loopback one.
int sparePort() {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  socklen_t len = sizeof a;
  const bool ok = fd >= 0 && ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 &&
                  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0;
  if (fd >= 0) ::close(fd);
  if (!ok) throw PacsError(std::string("listen: no spare port: ") + std::strerror(errno));
  return ntohs(a.sin_port);
}

void moveListenerToLoopback(int spare_port, int port) {
  int theirs = -1;  // DCMTK's listening socket: the one on the spare port
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator("/proc/self/fd", ec)) {
    int fd = -1;
    const std::string name = e.path().filename().string();
    if (std::from_chars(name.data(), name.data() + name.size(), fd).ec != std::errc()) continue;
    int listening = 0;
    socklen_t n = sizeof listening;
    sockaddr_storage a{};
    socklen_t len = sizeof a;
    if (::getsockopt(fd, SOL_SOCKET, SO_ACCEPTCONN, &listening, &n) != 0 || !listening ||
        ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0)
      continue;
    const int p = a.ss_family == AF_INET6 ? ntohs(reinterpret_cast<sockaddr_in6*>(&a)->sin6_port)
                                          : ntohs(reinterpret_cast<sockaddr_in*>(&a)->sin_port);
    if (p == spare_port) theirs = fd;
  }
  if (theirs < 0) throw PacsError("listen: DCMTK's listening socket not found (port " + std::to_string(spare_port) + ")");
  const int ours = ::socket(AF_INET, SOCK_STREAM, 0);
  const int yes = 1;
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (ours < 0 || ::setsockopt(ours, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof yes) != 0 ||
      ::bind(ours, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(ours, 64) != 0 ||
      ::dup2(ours, theirs) < 0) {
    const std::string why = std::strerror(errno);
    if (ours >= 0) ::close(ours);
    throw PacsError("listen: cannot listen on 127.0.0.1:" + std::to_string(port) + ": " + why);
  }
  ::close(ours);
  ::fcntl(theirs, F_SETFD, FD_CLOEXEC);
}

// The listener's TLS layer (TlsFiles): BCP 195 non-downgrading, the peer's certificate
// required and verified against the CA. Every problem names the file.
std::unique_ptr<DcmTLSTransportLayer> listenerTls(const TlsFiles& f) {
  for (const auto& [path, flag] : {std::pair{f.key, "--tls-key"}, {f.cert, "--tls-cert"}, {f.ca, "--tls-ca"}})
    if (path.empty()) throw InputError(std::string("listen: TLS needs ") + flag, "pacs");
  try {
    readPrivateFile(f.key.string(), "listen --tls-key " + f.key.string(), 1 << 16);  // 0600, ours
  } catch (const std::runtime_error& e) {
    throw InputError(e.what(), "pacs");
  }
  auto tls = std::make_unique<DcmTLSTransportLayer>(NET_ACCEPTOR, nullptr, OFTrue);
  const auto check = [](const OFCondition& c, const std::string& what) {
    if (c.bad()) throw InputError("listen: " + what + ": " + c.text(), "pacs");
  };
  check(tls->setTLSProfile(TSP_Profile_BCP195_ND), "TLS profile");
  check(tls->activateCipherSuites(), "TLS cipher suites");
  check(tls->setPrivateKeyFile(f.key.c_str(), DCF_Filetype_PEM), "--tls-key " + f.key.string());
  check(tls->setCertificateFile(f.cert.c_str(), DCF_Filetype_PEM), "--tls-cert " + f.cert.string());
  if (!tls->checkPrivateKeyMatchesCertificate())
    throw InputError("listen: --tls-key " + f.key.string() + " is not the key of --tls-cert " + f.cert.string(),
                     "pacs");
  check(tls->addTrustedCertificateFile(f.ca.c_str(), DCF_Filetype_PEM), "--tls-ca " + f.ca.string());
  tls->setCertificateVerification(DCV_requireCertificate);
  return tls;
}

class StoreScp : public DcmSCP {
 public:
  StoreScp(const ListenerOptions& o, const std::atomic<bool>& stop) : options_(o), stop_(stop) {
    quietDcmnet();
    DcmSCPConfig& cfg = getConfig();
    cfg.setPort(static_cast<Uint16>(o.port));
    cfg.setAETitle(o.aet.c_str());
    cfg.setConnectionBlockingMode(DUL_NOBLOCK);
    cfg.setConnectionTimeout(1);  // how often `stop` is looked at between associations
    cfg.setACSETimeout(static_cast<Uint32>(o.timeout_s));
    cfg.setDIMSETimeout(static_cast<Uint32>(o.timeout_s));
    cfg.setDIMSEBlockingMode(DIMSE_NONBLOCKING);
    cfg.setHostLookupEnabled(OFFalse);
    // One list holds at most 128 contexts (DCMTK's association configuration):
    // Verification, the usual image classes, then the other storage classes.
    const OFList<OFString> xfers = xferList(kReceivable);
    cfg.addPresentationContext(UID_VerificationSOPClass, xferList(kUncompressed));
    std::set<std::string> added;
    const auto add = [&](const char* cls) {
      if (added.size() >= 127 || !added.insert(cls).second) return;
      const OFCondition c = cfg.addPresentationContext(cls, xfers);
      if (c.bad()) spdlog::warn("pacs listen: SOP class {} not offered: {}", cls, c.text());
    };
    for (const char* cls : kFetchImageClasses) add(cls);
    for (int i = 0; i < numberOfDcmLongSCUStorageSOPClassUIDs; ++i) add(dcmLongSCUStorageSOPClassUIDs[i]);
    for (int i = 0; i < numberOfDcmAllStorageSOPClassUIDs; ++i) add(dcmAllStorageSOPClassUIDs[i]);
  }
  ListenerCounters counters;

 protected:
  OFCondition handleIncomingCommand(T_DIMSE_Message* msg, const DcmPresentationContextInfo& info) override {
    if (msg->CommandField != DIMSE_C_STORE_RQ) return DcmSCP::handleIncomingCommand(msg, info);
    T_DIMSE_C_StoreRQ& req = msg->msg.CStoreRQ;
    DcmDataset* received = nullptr;
    const OFCondition c = receiveSTORERequest(req, info.presentationContextID, received);
    std::unique_ptr<DcmDataset> ds(received);
    const std::string from = std::string(getPeerAETitle().c_str()) + "@" + getPeerIP().c_str();
    if (c.bad() || !ds) {
      ++counters.refused_objects;
      spdlog::error("pacs listen: malformed object {} from {} refused: {}", req.AffectedSOPInstanceUID, from,
                    c.bad() ? c.text() : "no data set");
      if (c == DIMSE_RECEIVEFAILED || c == DUL_PEERABORTEDASSOCIATION || c == DIMSE_READPDVFAILED) return c;
      sendSTOREResponse(info.presentationContextID, req, STATUS_STORE_Error_CannotUnderstand);
      return EC_Normal;
    }
    const std::string why = malformation(req, *ds);
    if (!why.empty()) {
      ++counters.refused_objects;
      spdlog::error("pacs listen: malformed object {} from {} refused: {}", req.AffectedSOPInstanceUID, from, why);
      return sendSTOREResponse(info.presentationContextID, req, STATUS_STORE_Error_DataSetDoesNotMatchSOPClass);
    }
    std::string save_error;
    const fs::path path = saveObject(*ds, options_.out_dir, save_error);
    if (path.empty()) {
      ++counters.refused_objects;
      spdlog::error("pacs listen: object {} from {} not stored: {}", req.AffectedSOPInstanceUID, from, save_error);
      return sendSTOREResponse(info.presentationContextID, req, STATUS_STORE_Refused_OutOfResources);
    }
    ++counters.stored;
    spdlog::info("pacs listen: stored {} from {}", path.string(), from);
    return sendSTOREResponse(info.presentationContextID, req, STATUS_Success);
  }

  OFBool checkCallingAETitleAccepted(const OFString& calling) override {
    std::string aet = calling.c_str();
    while (!aet.empty() && aet.back() == ' ') aet.pop_back();
    if (options_.accept_aets.empty() ||
        std::find(options_.accept_aets.begin(), options_.accept_aets.end(), aet) != options_.accept_aets.end())
      return OFTrue;
    ++counters.refused_associations;
    spdlog::warn("pacs listen: association from calling AE title \"{}\" refused (not an accepted AE title)", aet);
    return OFFalse;
  }

  OFBool checkCallingHostAccepted(const OFString& host_arg) override {
    // DcmSCP passes an empty host with host lookup off: the peer's address, then.
    const std::string host = host_arg.empty() ? getPeerIP().c_str() : host_arg.c_str();
    if (options_.allow_remote || isLoopback(host)) return OFTrue;
    ++counters.refused_associations;
    spdlog::warn("pacs listen: association from {} refused (not loopback; --allow-remote accepts it)", host);
    return OFFalse;
  }

  void notifyAssociationAcknowledge() override {
    spdlog::info("pacs listen: association from {} accepted", getPeerAETitle().c_str());
  }
  OFBool stopAfterConnectionTimeout() override { return stop_.load(); }
  OFBool stopAfterCurrentAssociation() override { return stop_.load(); }

 private:
  const ListenerOptions& options_;
  const std::atomic<bool>& stop_;
};

}  // namespace

ListenerCounters pacsListen(const ListenerOptions& options, const std::atomic<bool>& stop) {
  checkAeTitle(options.aet, "listen --aet");
  for (const std::string& a : options.accept_aets) checkAeTitle(a, "listen --accept-aet");
  std::error_code ec;
  fs::create_directories(options.out_dir, ec);
  if (ec) throw InputError(options.out_dir.string() + ": cannot create: " + ec.message(), "pacs");
  if (options.allow_remote && !options.tls)
    throw InputError("listen: --allow-remote needs TLS (--tls-key, --tls-cert, --tls-ca): beyond loopback only "
                     "peers with a certificate of the CA are heard (an AE title is a filter, not a key)",
                     "pacs");
  const std::unique_ptr<DcmTLSTransportLayer> tls = options.tls ? listenerTls(*options.tls) : nullptr;
  StoreScp scp(options, stop);
  if (tls) scp.getConfig().setTransportLayer(tls.get());
  const int spare = options.allow_remote ? 0 : sparePort();
  if (spare) scp.getConfig().setPort(static_cast<Uint16>(spare));
  OFCondition c = scp.openListenPort();
  if (c.bad()) throw PacsError("listen: cannot open port " + std::to_string(spare ? spare : options.port) + ": " + c.text());
  if (spare) moveListenerToLoopback(spare, options.port);
  spdlog::info("pacs listen: listening on port {} as {} (storing into {}; {})", options.port, options.aet,
               options.out_dir.string(),
               std::string(options.allow_remote ? "on every address" : "on 127.0.0.1 only") +
                   (tls ? ", TLS with peer certificates of " + options.tls->ca.string() : ", no TLS"));
  const std::uint64_t unreceived_before = g_unreceived_associations.load();
  c = scp.acceptAssociations();
  scp.counters.refused_associations += g_unreceived_associations.load() - unreceived_before;
  if (c.bad() && c != NET_EC_StopAfterConnectionTimeout && c != NET_EC_StopAfterAssociation)
    throw PacsError("listen: " + std::string(c.text()));
  spdlog::info("pacs listen: stopped ({} stored, {} objects refused, {} associations refused)",
               scp.counters.stored, scp.counters.refused_objects, scp.counters.refused_associations);
  return scp.counters;
}

}  // namespace carmd::drivers
