// DICOM objects received from the network (drivers/pacs_net.hpp): the C-STORE SCP
// gets a data set in the negotiated transfer syntax, without a file meta header. The
// first input byte picks the transfer syntax (implicit LE, explicit LE, explicit BE,
// deflated explicit LE); the rest is the data set, read by DCMTK as DIMSE does, then
// checked by receivedObjectProblem against the UIDs it carries (the command's) and
// against other ones. An input starting with "DICM"-preamble bytes (128 + "DICM") is
// read as a file instead, as `carmd pacs fetch` receives one.
#include <dcmtk/dcmdata/dcdatset.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcistrmb.h>
#include <dcmtk/dcmdata/dcxfer.h>

#include <cstring>

#include "drivers/dicom_pixels.hpp"
#include "drivers/pacs_net.hpp"
#include "fuzz/fuzz_support.hpp"

using namespace carmd;

namespace {
void check(DcmDataset& ds) {
  OFString cls, inst;
  ds.findAndGetOFString(DCM_SOPClassUID, cls);
  ds.findAndGetOFString(DCM_SOPInstanceUID, inst);
  (void)drivers::receivedObjectProblem(ds, cls.c_str(), inst.c_str());
  (void)drivers::receivedObjectProblem(ds, "1.2.840.10008.5.1.4.1.1.12.1", "1.2.3");
}
}  // namespace

CARMD_FUZZ_TARGET(pacs_received) {
  drivers::registerDicomDecoders();  // first: quiet() then overrides its log level
  fuzz::quiet();
  if (size < 1) return 0;
  if (size >= 132 && std::memcmp(data + 128, "DICM", 4) == 0) {
    const std::string path = fuzz::writeScratch("received.dcm", data, size);
    DcmFileFormat file;
    if (file.loadFile(path.c_str()).good() && file.getDataset()) check(*file.getDataset());
    return 0;
  }
  static const E_TransferSyntax kSyntaxes[] = {EXS_LittleEndianImplicit, EXS_LittleEndianExplicit,
                                               EXS_BigEndianExplicit, EXS_DeflatedLittleEndianExplicit};
  const E_TransferSyntax xfer = kSyntaxes[data[0] % 4];
  DcmInputBufferStream in;
  in.setBuffer(data + 1, static_cast<offile_off_t>(size - 1));
  in.setEos();
  DcmDataset ds;
  ds.transferInit();
  const OFCondition c = ds.read(in, xfer, EGL_noChange, DCM_MaxReadLength);
  ds.transferEnd();
  if (c.good()) check(ds);
  return 0;
}
