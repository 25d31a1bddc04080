// headway: command-line tools around the positioning core and server.
#include <cstdio>
#include <cstring>
#include <string>

#include "client/commands.h"

namespace {

struct Command {
  const char* name;
  const char* summary;
  int (*run)(int, char**);
};

constexpr Command kCommands[] = {
    {"sim", "simulate a walk with ground truth and write it as *.hwlog",
     headway::cli::RunSimCommand},
    {"bench-accuracy", "run an accuracy suite (sim, ilc, ipin, inria, oxford-steps) to JSON",
     headway::cli::RunBenchAccuracyCommand},
    {"dsp", "elliptic band-pass design: 'dsp ellip' (sections), 'dsp ellipord' (order)",
     headway::cli::RunDspCommand},
    {"map", "map descriptors: 'map office' (write the shipped office), 'map info', 'map render'",
     headway::cli::RunMapCommand},
    {"radiomap",
     "radio maps: 'radiomap build FLOOR_DIR -o F.radio' (Wi-Fi survey), 'radiomap info'",
     headway::cli::RunRadiomapCommand},
    {"calib", "magnetometer calibration: 'calib mag --log FILE' (ellipsoid fit + quality)",
     headway::cli::RunCalibCommand},
    {"train-modes", "train the carrying-mode classifier (Inria + simulation) and evaluate it",
     headway::cli::RunTrainModesCommand},
    {"tune-steps", "tune the step detector on one step data set, judge it on another",
     headway::cli::RunTuneStepsCommand},
    {"locate", "position a recorded walk offline (mpf, opf, kf, pdr) and write the track CSV",
     headway::cli::RunLocateCommand},
    {"replay", "stream a log to headwayd as a phone would and write the positions it returns",
     headway::cli::RunReplayCommand},
    {"load", "N simulated users streaming to headwayd in real time: latency, CPU, memory",
     headway::cli::RunLoadCommand},
    {"health", "is a server serving? (grpc.health.v1; exit 0 when SERVING)",
     headway::cli::RunHealthCommand},
    {"convert", "convert a recording (ilc, ipin, inria, oxford) to *.hwlog",
     headway::cli::RunConvertCommand},
};

void PrintUsage(std::FILE* out) {
  std::fprintf(out, "usage: headway COMMAND [flags]\n\ncommands:\n");
  for (const Command& c : kCommands) std::fprintf(out, "  %-16s %s\n", c.name, c.summary);
  std::fprintf(out, "\n'headway COMMAND --help' describes a command's flags.\n");
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h") ||
      !std::strcmp(argv[1], "help")) {
    PrintUsage(argc < 2 ? stderr : stdout);
    return argc < 2 ? headway::cli::kExitUsage : headway::cli::kExitOk;
  }
  for (const Command& c : kCommands) {
    if (std::string(argv[1]) == c.name) return c.run(argc, argv);
  }
  std::fprintf(stderr, "headway: unknown command '%s'\n\n", argv[1]);
  PrintUsage(stderr);
  return headway::cli::kExitUsage;
}
