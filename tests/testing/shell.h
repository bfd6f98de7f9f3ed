// Test helpers for running the project's command-line tools from a test:
// files in and out, shell quoting, and running a command with its standard
// output captured and its standard error written to a file. Shared by the
// CLI tests (tests/client/cli_test.cc) and the TLS tests
// (tests/server/tls_test.cc). Header-only, test code only.
#ifndef BLINDSPOT_TESTS_TESTING_SHELL_H_
#define BLINDSPOT_TESTS_TESTING_SHELL_H_

#include <sys/wait.h>

#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "gtest/gtest.h"

namespace blindspot::testing {

inline std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

inline void WriteAll(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out << text;
}

// `arg` as one POSIX shell word (single quotes).
inline std::string Quote(const std::string& arg) {
  std::string q = "'";
  for (char c : arg) {
    if (c == '\'') {
      q += "'\\''";
    } else {
      q += c;
    }
  }
  return q + "'";
}

struct CliResult {
  int exit_code = -1;  // -1: did not exit normally
  std::string out;
  std::string err;
};

// Runs `binary --target=TARGET ARGS...` with stdin from /dev/null, stdout
// captured and stderr written to `err_path` (and read back).
inline CliResult RunCli(const std::string& binary, const std::string& target,
                        const std::vector<std::string>& args,
                        const std::string& err_path) {
  std::string command = Quote(binary) + " --target=" + target;
  for (const std::string& a : args) command += " " + Quote(a);
  command += " 2>" + Quote(err_path) + " </dev/null";
  CliResult result;
  FILE* pipe = ::popen(command.c_str(), "r");
  EXPECT_NE(pipe, nullptr) << command;
  if (pipe == nullptr) return result;
  char buffer[4096];
  size_t n;
  while ((n = std::fread(buffer, 1, sizeof(buffer), pipe)) > 0) {
    result.out.append(buffer, n);
  }
  const int status = ::pclose(pipe);
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  result.err = ReadAll(err_path);
  return result;
}

}  // namespace blindspot::testing

#endif  // BLINDSPOT_TESTS_TESTING_SHELL_H_
