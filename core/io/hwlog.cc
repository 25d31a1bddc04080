#include "core/io/hwlog.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "core/io/proto_convert.h"
#include "google/protobuf/io/coded_stream.h"

namespace headway::io {

absl::StatusOr<std::unique_ptr<HwlogWriter>> HwlogWriter::Create(const std::string& path,
                                                                 v1::LogHeader header,
                                                                 double batch_s) {
  if (!(batch_s > 0 && batch_s <= 60)) {
    return absl::InvalidArgumentError("ImuBatch length must be in (0, 60] s");
  }
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) {
    return absl::PermissionDeniedError(
        absl::StrCat(path, ": cannot create: ", std::strerror(errno)));
  }
  std::unique_ptr<HwlogWriter> w(new HwlogWriter(f, path, SToNs(batch_s)));
  if (std::fwrite(kHwlogMagic, 1, sizeof kHwlogMagic, f) != sizeof kHwlogMagic) {
    return absl::DataLossError(absl::StrCat(path, ": write failed"));
  }
  header.set_format_version(kHwlogFormatVersion);
  absl::Status s = w->WriteDelimited(header);
  if (!s.ok()) return s;
  return w;
}

HwlogWriter::~HwlogWriter() { Close().IgnoreError(); }

absl::Status HwlogWriter::WriteDelimited(const google::protobuf::MessageLite& m) {
  if (file_ == nullptr) return absl::FailedPreconditionError(absl::StrCat(path_, ": closed"));
  const size_t size = m.ByteSizeLong();
  if (size > kHwlogMaxRecordBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat(path_, ": record of ", size, " bytes too large"));
  }
  buffer_.clear();
  {
    google::protobuf::io::StringOutputStream sos(&buffer_);
    google::protobuf::io::CodedOutputStream cos(&sos);
    cos.WriteVarint32(static_cast<uint32_t>(size));
    m.SerializeWithCachedSizes(&cos);
  }
  if (std::fwrite(buffer_.data(), 1, buffer_.size(), file_) != buffer_.size()) {
    return absl::DataLossError(absl::StrCat(path_, ": write failed: ", std::strerror(errno)));
  }
  return absl::OkStatus();
}

absl::Status HwlogWriter::FlushBatch() {
  if (batch_.imu().samples_size() == 0) return absl::OkStatus();
  batch_.mutable_imu()->set_seq(++seq_);
  absl::Status s = WriteDelimited(batch_);
  batch_.Clear();
  return s;
}

absl::Status HwlogWriter::WriteImu(const ImuSample& sample) {
  if (batch_.imu().samples_size() == 0) batch_start_ns_ = sample.t_ns;
  ToProto(sample, batch_.mutable_imu()->add_samples());
  return sample.t_ns - batch_start_ns_ >= batch_ns_ ? FlushBatch() : absl::OkStatus();
}

absl::Status HwlogWriter::Write(const v1::LogRecord& record) {
  if (!record.has_pose_truth() && !record.has_step_truth()) {
    if (absl::Status s = FlushBatch(); !s.ok()) return s;
  }
  return WriteDelimited(record);
}

absl::Status HwlogWriter::Close() {
  if (file_ == nullptr) return absl::OkStatus();
  absl::Status flushed = FlushBatch();
  const bool ok = std::fflush(file_) == 0 && std::fclose(file_) == 0;
  file_ = nullptr;
  if (!flushed.ok()) return flushed;
  return ok ? absl::OkStatus() : absl::DataLossError(absl::StrCat(path_, ": close failed"));
}

HwlogReader::HwlogReader(int fd, std::string path)
    : path_(std::move(path)), stream_(std::make_unique<google::protobuf::io::FileInputStream>(fd)) {
  stream_->SetCloseOnDelete(true);
}

absl::Status HwlogReader::Error(absl::string_view reason) const {
  return absl::InvalidArgumentError(
      absl::StrCat(path_, ": record ", record_index_, " (byte ", offset_, "): ", reason));
}

absl::StatusOr<std::unique_ptr<HwlogReader>> HwlogReader::Open(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    const std::string msg = absl::StrCat(path, ": cannot open: ", std::strerror(err));
    return err == ENOENT ? absl::NotFoundError(msg) : absl::PermissionDeniedError(msg);
  }
  std::unique_ptr<HwlogReader> r(new HwlogReader(fd, path));
  char magic[sizeof kHwlogMagic];
  {
    google::protobuf::io::CodedInputStream in(r->stream_.get());
    if (!in.ReadRaw(magic, sizeof magic) || std::memcmp(magic, kHwlogMagic, sizeof magic) != 0) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": not a headway log (bad magic)"));
    }
  }
  r->offset_ = sizeof magic;
  absl::StatusOr<bool> got = r->ReadDelimited(&r->header_, /*eof_ok=*/false);
  if (!got.ok()) return got.status();
  if (r->header_.format_version() != kHwlogFormatVersion) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": unsupported format_version ", r->header_.format_version(),
                     " (this build reads ", kHwlogFormatVersion, ")"));
  }
  return r;
}

absl::StatusOr<bool> HwlogReader::ReadDelimited(google::protobuf::MessageLite* m, bool eof_ok) {
  // Clean end of file: no byte left before the next record.
  const void* data;
  int n = 0;
  while (n == 0) {
    if (!stream_->Next(&data, &n)) {
      if (eof_ok) return false;
      return Error("unexpected end of file");
    }
  }
  stream_->BackUp(n);
  // A fresh CodedInputStream per record keeps the 2 GiB total-bytes limit
  // from applying to the whole file.
  google::protobuf::io::CodedInputStream in(stream_.get());
  uint32_t size;
  if (!in.ReadVarint32(&size)) return Error("truncated length prefix");
  if (size > kHwlogMaxRecordBytes) {
    return Error(
        absl::StrCat("length ", size, " exceeds the ", kHwlogMaxRecordBytes, "-byte limit"));
  }
  const auto limit = in.PushLimit(static_cast<int>(size));
  if (!m->ParseFromCodedStream(&in) || !in.ConsumedEntireMessage()) {
    return Error(absl::StrCat("cannot parse ", size, "-byte message (truncated or corrupt)"));
  }
  in.PopLimit(limit);
  offset_ += in.CurrentPosition();
  ++record_index_;
  return true;
}

absl::StatusOr<bool> HwlogReader::Next(v1::LogRecord* record) {
  return ReadDelimited(record, /*eof_ok=*/true);
}

absl::StatusOr<std::unique_ptr<HwlogSource>> HwlogSource::Open(const std::string& path) {
  absl::StatusOr<std::unique_ptr<HwlogReader>> r = HwlogReader::Open(path);
  if (!r.ok()) return r.status();
  return std::unique_ptr<HwlogSource>(new HwlogSource(*std::move(r)));
}

absl::StatusOr<bool> HwlogSource::Next(SensorEvent* event) {
  v1::LogRecord rec;
  while (pending_.empty()) {
    absl::StatusOr<bool> got = reader_->Next(&rec);
    if (!got.ok()) return got.status();
    if (!*got) return false;
    switch (rec.record_case()) {
      case v1::LogRecord::kImu: {
        std::vector<ImuSample> samples;
        if (absl::Status st = SamplesFromProto(rec.imu(), &samples); !st.ok())
          return absl::DataLossError(
              absl::StrCat(reader_->path(), ": ImuBatch ", rec.imu().seq(), ": ", st.message()));
        pending_.insert(pending_.end(), samples.begin(), samples.end());
        break;
      }
      case v1::LogRecord::kBeaconScan:
        *event = FromProto(rec.beacon_scan());
        return true;
      case v1::LogRecord::kBeaconFix:
        *event = FromProto(rec.beacon_fix());
        return true;
      case v1::LogRecord::kPressure:
        *event = PressureSample{rec.pressure().t_ns(), rec.pressure().pressure_hpa()};
        return true;
      default:
        break;  // truth and unknown (newer) records
    }
  }
  *event = pending_.front();
  pending_.pop_front();
  return true;
}

absl::StatusOr<HwlogTruth> ReadHwlogTruth(const std::string& path) {
  absl::StatusOr<std::unique_ptr<HwlogReader>> r = HwlogReader::Open(path);
  if (!r.ok()) return r.status();
  HwlogTruth truth;
  v1::LogRecord rec;
  while (true) {
    absl::StatusOr<bool> got = (*r)->Next(&rec);
    if (!got.ok()) return got.status();
    if (!*got) return truth;
    if (rec.has_pose_truth()) truth.poses.push_back(FromProto(rec.pose_truth()));
    if (rec.has_step_truth()) truth.steps.push_back(FromProto(rec.step_truth()));
  }
}

}  // namespace headway::io
