#include "core/eval/suite_util.h"

namespace headway::eval::suite {

absl::StatusOr<Struct> RunIpin(const AccuracyOptions& o) {
  Struct result;
  int files = 0;
  int64_t landmarks_total = 0;
  // The published layout keeps the logfiles in training/ (and the
  // competition's other folders) beside READMEs: take every *.txt below
  // data_dir that is a logfile, and list what was skipped.
  std::vector<fs::path> candidates;
  std::error_code ec;
  for (fs::recursive_directory_iterator it(o.data_dir, ec), end; !ec && it != end;
       it.increment(ec)) {
    if (it->is_regular_file(ec) && it->path().extension() == ".txt") {
      candidates.push_back(it->path());
    }
  }
  if (ec) return absl::NotFoundError(absl::StrCat(o.data_dir, ": ", ec.message()));
  std::sort(candidates.begin(), candidates.end());
  for (const fs::path& file : candidates) {
    if (!io::LooksLikeIpinLogfile(file.string())) {
      AppendString(&result, "skipped_files", fs::relative(file, o.data_dir).string());
      continue;
    }
    absl::StatusOr<std::vector<io::IpinLandmark>> marks = io::ReadIpinLandmarks(file.string());
    if (!marks.ok()) return marks.status();
    absl::StatusOr<std::unique_ptr<io::IpinReader>> reader = io::IpinReader::Open(file.string());
    if (!reader.ok()) return reader.status();
    io::IpinReader* raw = reader->get();
    ImuMerger merger(*std::move(reader));
    SensorEvent e;
    while (true) {
      absl::StatusOr<bool> got = merger.Next(&e);
      if (!got.ok()) return got.status();
      if (!*got) break;
    }
    Struct seq;
    Set(&seq, "name", file.stem().string());
    Set(&seq, "landmarks", static_cast<double>(marks->size()));
    Set(&seq, "imu_samples", static_cast<double>(merger.stats().imu_out));
    Set(&seq, "other_events", static_cast<double>(merger.stats().other_out));
    Struct* types = Child(&seq, "lines_by_type");
    for (const auto& [t, n] : raw->stats().lines_by_type) Set(types, t, static_cast<double>(n));
    Append(&result, "sequences", std::move(seq));
    landmarks_total += static_cast<int64_t>(marks->size());
    ++files;
  }
  if (files == 0)
    return absl::NotFoundError(
        absl::StrCat(o.data_dir, ": no IPIN logfiles (*.txt with ACCE;/GYRO;/POSI; lines)"));
  Struct* summary = Child(&result, "summary");
  Set(summary, "sequences", files);
  Set(summary, "landmarks", static_cast<double>(landmarks_total));
  return result;
}

}  // namespace headway::eval::suite
