// A real redis-server on loopback for the shared-store tests: its own port,
// its own folder, started and stopped by the test (Debian's redis-server,
// installed by scripts/setup-deps.sh).
#ifndef HEADWAY_TESTS_SERVER_REDIS_FIXTURE_H_
#define HEADWAY_TESTS_SERVER_REDIS_FIXTURE_H_

#include <hiredis/hiredis.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <string>
#include <thread>
#include <vector>

#include "gtest/gtest.h"

namespace headway::testing {

class RedisServer {
 public:
  // `dir`: its working folder (append-only file with `persistent`).
  RedisServer(std::string dir, bool persistent) : dir_(std::move(dir)), persistent_(persistent) {
    port_ = FreePort();
  }
  ~RedisServer() { Stop(); }

  // Starts it and waits until it answers; false (with a test failure) when
  // it does not.
  bool Start() {
    pid_ = fork();
    if (pid_ == 0) {
      const std::string port = std::to_string(port_);
      const char* persist = persistent_ ? "yes" : "no";
      const std::string log = dir_ + "/redis.log";
      execlp("redis-server", "redis-server", "--port", port.c_str(), "--bind", "127.0.0.1", "--dir",
             dir_.c_str(), "--save", "", "--appendonly", persist, "--appendfsync", "always",
             "--loglevel", "warning", "--logfile", log.c_str(), static_cast<char*>(nullptr));
      _exit(127);
    }
    for (int i = 0; i < 200; ++i) {
      if (Ping()) return true;
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        ADD_FAILURE() << "redis-server exited at start (status " << status
                      << "); scripts/setup-deps.sh installs it";
        return false;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(25));
    }
    ADD_FAILURE() << "redis-server did not answer on port " << port_;
    return false;
  }
  // SIGKILL (nothing flushed beyond what --appendfsync always wrote).
  void Stop() {
    if (pid_ <= 0) return;
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }
  // Frozen (SIGSTOP): connections are accepted by the kernel, nothing is
  // answered. Thaw resumes it.
  void Freeze() { kill(pid_, SIGSTOP); }
  void Thaw() { kill(pid_, SIGCONT); }
  int port() const { return port_; }

  // A raw command, for what the store itself never writes; the reply's
  // string or integer as text ("" for nil or errors).
  std::string Command(const std::vector<std::string>& args) const {
    timeval tv{1, 0};
    redisContext* c = redisConnectWithTimeout("127.0.0.1", port_, tv);
    std::string out;
    if (c != nullptr && c->err == 0) {
      std::vector<const char*> argv;
      std::vector<size_t> len;
      for (const std::string& a : args) {
        argv.push_back(a.data());
        len.push_back(a.size());
      }
      auto* r = static_cast<redisReply*>(
          redisCommandArgv(c, static_cast<int>(argv.size()), argv.data(), len.data()));
      if (r != nullptr) {
        if (r->type == REDIS_REPLY_STRING || r->type == REDIS_REPLY_STATUS)
          out.assign(r->str, r->len);
        if (r->type == REDIS_REPLY_INTEGER) out = std::to_string(r->integer);
        freeReplyObject(r);
      }
    }
    if (c != nullptr) redisFree(c);
    return out;
  }
  bool Ping() const { return Command({"PING"}) == "PONG"; }

 private:
  static int FreePort() {
    const int fd = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t n = sizeof(a);
    bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a));
    getsockname(fd, reinterpret_cast<sockaddr*>(&a), &n);
    close(fd);
    return ntohs(a.sin_port);
  }

  std::string dir_;
  bool persistent_;
  int port_ = 0;
  pid_t pid_ = -1;
};

}  // namespace headway::testing

#endif  // HEADWAY_TESTS_SERVER_REDIS_FIXTURE_H_
