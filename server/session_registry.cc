#include "server/session_registry.h"

#include "absl/strings/str_cat.h"

namespace headway::server {

std::shared_ptr<Session> SessionRegistry::Find(const std::string& user,
                                               const std::string& id) const {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = sessions_.find({user, id});
  return it == sessions_.end() ? nullptr : it->second;
}

absl::Status SessionRegistry::Insert(std::shared_ptr<Session> s) {
  std::lock_guard<std::mutex> lock(mu_);
  if (sessions_.count({s->user, s->id})) return absl::AlreadyExistsError("session exists");
  if (static_cast<int>(sessions_.size()) >= max_sessions_)
    return absl::ResourceExhaustedError(
        absl::StrCat("the server holds its maximum of ", max_sessions_, " sessions"));
  int& mine = per_user_[s->user];
  if (mine >= max_per_user_)
    return absl::ResourceExhaustedError(
        absl::StrCat("this user holds its maximum of ", max_per_user_, " sessions; end one first"));
  ++mine;
  sessions_[{s->user, s->id}] = std::move(s);
  changes_.Bump();
  return absl::OkStatus();
}

void SessionRegistry::Erase(const Session& s) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = sessions_.find({s.user, s.id});
  if (it == sessions_.end() || it->second.get() != &s) return;
  sessions_.erase(it);
  if (--per_user_[s.user] == 0) per_user_.erase(s.user);
  changes_.Bump();
}

std::vector<std::shared_ptr<Session>> SessionRegistry::All() const {
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<std::shared_ptr<Session>> all;
  all.reserve(sessions_.size());
  for (const auto& [key, s] : sessions_) all.push_back(s);
  return all;
}

std::vector<std::shared_ptr<Session>> SessionRegistry::OfUser(const std::string& user) const {
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<std::shared_ptr<Session>> mine;
  for (auto it = sessions_.lower_bound({user, ""});
       it != sessions_.end() && it->first.first == user; ++it)
    mine.push_back(it->second);
  return mine;
}

size_t SessionRegistry::size() const {
  std::lock_guard<std::mutex> lock(mu_);
  return sessions_.size();
}

UserState SessionRegistry::LearntBy(const std::string& user) const {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = learnt_.find(user);
  return it == learnt_.end() ? UserState{} : it->second;
}

void SessionRegistry::SetLearnt(const std::string& user, const UserState& u) {
  std::lock_guard<std::mutex> lock(mu_);
  learnt_[user] = u;
  learnt_changed_.insert(user);
}

std::map<std::string, UserState> SessionRegistry::TakeChangedLearnt() {
  std::lock_guard<std::mutex> lock(mu_);
  std::map<std::string, UserState> out;
  for (const std::string& user : learnt_changed_) out[user] = learnt_[user];
  learnt_changed_.clear();
  return out;
}

void SessionRegistry::MarkLearntChanged(const std::map<std::string, UserState>& users) {
  std::lock_guard<std::mutex> lock(mu_);
  for (const auto& [user, u] : users) learnt_changed_.insert(user);
}

std::map<std::string, UserState> SessionRegistry::AllLearnt() const {
  std::lock_guard<std::mutex> lock(mu_);
  return learnt_;
}

void SessionRegistry::SetAllLearnt(std::map<std::string, UserState> users) {
  std::lock_guard<std::mutex> lock(mu_);
  learnt_ = std::move(users);
}

}  // namespace headway::server
