// Subcommands of the `headway` CLI. Each takes the full argv (argv[1] is the
// subcommand name) and returns the process exit code.
#ifndef HEADWAY_CLIENT_COMMANDS_H_
#define HEADWAY_CLIENT_COMMANDS_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "core/calib/mag_calibration.h"
#include "core/pipeline/pipeline.h"

namespace headway::cli {

int RunSimCommand(int argc, char** argv);
int RunBenchAccuracyCommand(int argc, char** argv);
int RunConvertCommand(int argc, char** argv);
int RunLocateCommand(int argc, char** argv);
// Fits a magnetometer calibration from a two-axis rotation capture (locate,
// replay).
absl::StatusOr<calib::MagCalibration> CalibrationFromLog(const std::string& path);
// Prints the track's errors against the log's ground truth, if it has any.
void PrintTruthErrors(const std::string& format, const std::string& log,
                      const std::vector<PositionEstimate>& track);
int RunReplayCommand(int argc, char** argv);
int RunLoadCommand(int argc, char** argv);
int RunHealthCommand(int argc, char** argv);
int RunDspCommand(int argc, char** argv);
int RunTrainModesCommand(int argc, char** argv);
int RunTuneStepsCommand(int argc, char** argv);
int RunCalibCommand(int argc, char** argv);
int RunMapCommand(int argc, char** argv);
int RunRadiomapCommand(int argc, char** argv);

// Exit codes.
inline constexpr int kExitOk = 0;
inline constexpr int kExitFailure = 1;  // the work failed (bad data, I/O)
inline constexpr int kExitUsage = 2;    // bad command line

}  // namespace headway::cli

#endif  // HEADWAY_CLIENT_COMMANDS_H_
