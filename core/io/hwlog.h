// The *.hwlog recording format: magic, a length-delimited LogHeader, then
// length-delimited LogRecord messages (proto/headway/v1/hwlog.proto).
#ifndef HEADWAY_CORE_IO_HWLOG_H_
#define HEADWAY_CORE_IO_HWLOG_H_

#include <cstdint>
#include <cstdio>
#include <deque>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "core/io/sensor_stream.h"
#include "google/protobuf/io/zero_copy_stream_impl.h"
#include "headway/v1/hwlog.pb.h"

namespace headway::io {

inline constexpr char kHwlogMagic[8] = {'H', 'W', 'L', 'O', 'G', '\0', '\0', '\1'};
inline constexpr uint32_t kHwlogFormatVersion = 1;
inline constexpr uint32_t kHwlogMaxRecordBytes = 16 << 20;

class HwlogWriter {
 public:
  // Creates (truncates) `path` and writes the magic and the header
  // (format_version is set by the writer). IMU samples given to WriteImu are
  // grouped into ImuBatch records spanning about batch_s, numbered from 1.
  static absl::StatusOr<std::unique_ptr<HwlogWriter>> Create(const std::string& path,
                                                             v1::LogHeader header,
                                                             double batch_s = 1.0);
  ~HwlogWriter();
  absl::Status WriteImu(const ImuSample& sample);
  // Writes a record; a sensor record first flushes the open IMU batch so
  // that sensor records stay in time order (truth records do not).
  absl::Status Write(const v1::LogRecord& record);
  // Flushes and closes; further writes fail. Also called by the destructor.
  absl::Status Close();

 private:
  HwlogWriter(std::FILE* f, std::string path, int64_t batch_ns)
      : file_(f), path_(std::move(path)), batch_ns_(batch_ns) {}
  absl::Status WriteDelimited(const google::protobuf::MessageLite& m);
  absl::Status FlushBatch();
  std::FILE* file_;
  std::string path_;
  std::string buffer_;
  int64_t batch_ns_;
  v1::LogRecord batch_;
  int64_t batch_start_ns_ = 0;
  uint64_t seq_ = 0;
};

// Reads records one at a time in constant memory. Errors name the file, the
// record index and byte offset.
class HwlogReader {
 public:
  static absl::StatusOr<std::unique_ptr<HwlogReader>> Open(const std::string& path);
  const v1::LogHeader& header() const { return header_; }
  const std::string& path() const { return path_; }
  // False at a clean end of file.
  absl::StatusOr<bool> Next(v1::LogRecord* record);

 private:
  HwlogReader(int fd, std::string path);
  absl::StatusOr<bool> ReadDelimited(google::protobuf::MessageLite* m, bool eof_ok);
  absl::Status Error(absl::string_view reason) const;

  std::string path_;
  std::unique_ptr<google::protobuf::io::FileInputStream> stream_;  // owns the fd
  v1::LogHeader header_;
  int64_t record_index_ = 0;  // 0 = header
  int64_t offset_ = 0;        // bytes consumed before the current record
};

// The sensor events of a hwlog (truth records are skipped; read them with
// ReadHwlogTruth). ImuBatch samples come out one ImuSample at a time.
class HwlogSource : public SensorSource {
 public:
  static absl::StatusOr<std::unique_ptr<HwlogSource>> Open(const std::string& path);
  absl::StatusOr<bool> Next(SensorEvent* event) override;
  const v1::LogHeader& header() const { return reader_->header(); }

 private:
  explicit HwlogSource(std::unique_ptr<HwlogReader> r) : reader_(std::move(r)) {}
  std::unique_ptr<HwlogReader> reader_;
  std::deque<ImuSample> pending_;
};

struct HwlogTruth {
  std::vector<PoseTruth> poses;
  std::vector<StepTruth> steps;
};
absl::StatusOr<HwlogTruth> ReadHwlogTruth(const std::string& path);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_HWLOG_H_
