// Walking a folder tree for the recordings in it.
#ifndef HEADWAY_CORE_IO_FILES_H_
#define HEADWAY_CORE_IO_FILES_H_

#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace headway::io {

// Every regular file below `root` that `keep` accepts, in path order.
// Symbolic links to folders are followed (a copy of a dataset is often a
// tree of links), but no folder is entered twice, so a link back up cannot
// loop. NotFound when `root` is not a folder.
absl::StatusOr<std::vector<std::filesystem::path>> FilesBelow(
    const std::string& root, const std::function<bool(const std::filesystem::path&)>& keep);

}  // namespace headway::io

#endif  // HEADWAY_CORE_IO_FILES_H_
