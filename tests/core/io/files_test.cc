#include "core/io/files.h"

#include <filesystem>

#include "gtest/gtest.h"
#include "tests/test_util.h"

namespace headway::io {
namespace {

namespace fs = std::filesystem;
using ::headway::testing::ScratchDir;
using ::headway::testing::WriteFile;

// A dataset copied as a tree of links is walked whole, in path order, and a
// link back up the tree neither loops nor lists a file twice.
TEST(FilesTest, FollowsLinkedFoldersOnceInPathOrder) {
  const std::string data = ScratchDir() + "/data", root = ScratchDir() + "/root";
  fs::create_directories(data + "/F2");
  fs::create_directories(root + "/site1/F1");
  WriteFile(data + "/F2/floor_info.json", "{}");
  WriteFile(root + "/site1/F1/floor_info.json", "{}");
  WriteFile(root + "/site1/F1/notes.txt", "");
  fs::create_directory_symlink(data + "/F2", root + "/site1/F2");
  fs::create_directory_symlink("..", root + "/site1/up");  // a loop
  fs::create_directory_symlink(root + "/missing", root + "/dangling");
  auto found =
      FilesBelow(root, [](const fs::path& p) { return p.filename() == "floor_info.json"; });
  ASSERT_TRUE(found.ok()) << found.status();
  ASSERT_EQ(found->size(), 2u);
  EXPECT_EQ((*found)[0], fs::path(root + "/site1/F1/floor_info.json"));
  EXPECT_EQ((*found)[1], fs::path(root + "/site1/F2/floor_info.json"));
  EXPECT_EQ(FilesBelow(root + "/nope", [](const fs::path&) { return true; }).status().code(),
            absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace headway::io
