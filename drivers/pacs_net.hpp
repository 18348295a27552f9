#pragma once
// DICOM networking with a PACS, on DCMTK's DcmSCU and DcmSCP: C-ECHO, C-STORE of
// files, C-FIND (study root) + C-GET of a study into a directory, and a C-STORE SCP
// that receives what a workstation pushes. Every peer is named "AET@HOST:PORT" in
// messages; a refused store names the DIMSE status.
#include <atomic>
#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "core/error.hpp"

class DcmDataset;  // DCMTK

namespace carmd::drivers {

// A PACS (or any DICOM application entity) on the network.
struct PacsPeer {
  std::string aet;
  std::string host;
  int port = 104;
  std::string str() const;  // "AET@HOST:PORT"
};

// "AET@HOST:PORT"; `what` names where the text came from (a flag, a key). Throws InputError.
PacsPeer parsePacsPeer(const std::string& text, const std::string& what);
// An AE title: 1..16 characters, no backslash or control characters. Throws InputError.
void checkAeTitle(const std::string& aet, const std::string& what);

// A network or DIMSE failure with a PACS: a runtime failure (exit 1).
class PacsError : public RuntimeFailure {
 public:
  explicit PacsError(const std::string& what) : RuntimeFailure(what, "pacs") {}
};

// What the PACS was asked for does not exist there (a study, a patient): bad input (exit 2).
class PacsNotFound : public InputError {
 public:
  explicit PacsNotFound(const std::string& what) : InputError(what, "pacs") {}
};

struct PacsSession {
  std::string calling_aet = "CARMD";
  int timeout_s = 30;  // TCP connect, association (ACSE) and each DIMSE message
};

// C-ECHO. Throws PacsError.
void pacsEcho(const PacsPeer& peer, const PacsSession& session);

// C-STOREs the files on one association, in order; returns their SOP Instance UIDs.
// A status other than success or warning throws PacsError naming the PACS, the file
// and the DIMSE status; files before it are stored.
std::vector<std::string> pacsStore(const PacsPeer& peer, const PacsSession& session,
                                   const std::vector<std::filesystem::path>& files);

struct FetchQuery {
  std::string study_uid;   // either this
  std::string patient_id;  // or this (every study of the patient)
};

struct FetchResult {
  std::vector<std::string> studies;             // Study Instance UIDs found by C-FIND
  std::vector<std::filesystem::path> files;     // out_dir/<SOPInstanceUID>.dcm, as received
};

// C-FIND (study root, STUDY level) for the query, then C-GET of each study found, its
// objects written as out_dir/<SOPInstanceUID>.dcm in the transfer syntax they came
// in. No study found: PacsNotFound. A failed or incomplete C-GET: PacsError.
FetchResult pacsFetch(const PacsPeer& peer, const PacsSession& session, const FetchQuery& query,
                      const std::filesystem::path& out_dir);

// DICOM over TLS (PS3.15 B.1, the BCP 195 non-downgrading profile) with both ends
// authenticated by certificates: the listener's key and certificate (PEM), and the
// certificate authority its peers' certificates must be signed by. The key file is a
// secret: carmd's user's own, mode 0600 (core/secret_file.hpp).
struct TlsFiles {
  std::filesystem::path key, cert, ca;
};

struct ListenerOptions {
  int port = 11112;
  std::string aet = "CARMD";
  std::filesystem::path out_dir;
  std::vector<std::string> accept_aets;  // empty: any calling AE title
  // false: associations from non-loopback hosts are refused. true needs `tls`: an AE
  // title is a filter, not a key, so beyond loopback only peers that present a
  // certificate of the CA are heard.
  bool allow_remote = false;
  std::optional<TlsFiles> tls;  // set: every association is TLS with a peer certificate
  int timeout_s = 30;
};

struct ListenerCounters {
  std::uint64_t stored = 0;
  std::uint64_t refused_objects = 0;
  std::uint64_t refused_associations = 0;  // AE title, host, or TLS handshake (no or a foreign certificate)
};

// Why an object the C-STORE SCP received cannot be stored ("" when it can): its UIDs
// against the C-STORE command's, and native pixel data against the size its attributes
// declare. What pacsListen checks before saving; a free function for tests and fuzz/.
std::string receivedObjectProblem(DcmDataset& ds, const std::string& command_sop_class,
                                  const std::string& command_sop_instance);

// A C-STORE SCP: stores each valid object as out_dir/<SOPInstanceUID>.dcm, refuses
// (with an error log and a failure status) objects that are malformed, and refuses
// associations from AE titles not accepted; runs until `stop` (checked every second).
// DCMTK 3.6.7's DcmSCP listens on every interface: loopback-only is enforced per
// association (the peer's address) unless allow_remote. Throws PacsError when the
// port cannot be opened, InputError when allow_remote has no TLS or a TLS file is
// missing, unreadable, not 0600 (the key) or not PEM.
ListenerCounters pacsListen(const ListenerOptions& options, const std::atomic<bool>& stop);

}  // namespace carmd::drivers
