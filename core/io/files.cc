#include "core/io/files.h"

#include <algorithm>
#include <set>

#include "absl/strings/str_cat.h"

namespace headway::io {

namespace fs = std::filesystem;

absl::StatusOr<std::vector<fs::path>> FilesBelow(const std::string& root,
                                                 const std::function<bool(const fs::path&)>& keep) {
  std::error_code ec;
  if (!fs::is_directory(root, ec))
    return absl::NotFoundError(absl::StrCat(root, ": not a directory"));
  std::set<fs::path> seen{fs::canonical(root, ec)};
  std::vector<fs::path> out;
  for (fs::recursive_directory_iterator
           it(root, fs::directory_options::follow_directory_symlink, ec),
       end;
       !ec && it != end; it.increment(ec)) {
    if (it->is_directory(ec)) {
      const fs::path real = fs::canonical(it->path(), ec);
      if (ec || !seen.insert(real).second) it.disable_recursion_pending();
      ec.clear();  // a dangling link is not the walk's end
    } else if (it->is_regular_file(ec) && keep(it->path())) {
      out.push_back(it->path());
    }
  }
  if (ec) return absl::NotFoundError(absl::StrCat(root, ": ", ec.message()));
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace headway::io
