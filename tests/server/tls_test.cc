// TLS and mutual TLS of the gRPC port (ServerOptions::tls_cert_file,
// tls_key_file, tls_client_ca_file) with the client library's
// TlsChannelCredentials / ConfigureTls (client/client.h) and blindspot-cli's
// --tls_* flags, over a real in-process server on 127.0.0.1:0.
//
// The certificates are made at test time with /usr/bin/openssl (EC P-256
// keys, valid one day) in a temporary directory, once per suite:
//   ca.pem / ca.key          the CA of the deployment
//   server.pem / server.key  signed by ca, subjectAltName IP:127.0.0.1,
//                            DNS:localhost (serverAuth)
//   client.pem / client.key  signed by ca (clientAuth)
//   rogue_ca.pem             another CA, and rogue_client.pem / .key
//                            signed by it
// Without /usr/bin/openssl every test is skipped.
//
// A refused connection (handshake failure: untrusted certificate, no or a
// foreign client certificate under mutual TLS, plaintext against TLS) ends
// the call UNAVAILABLE, whichever side refused.
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "blindspot/v1/planner.pb.h"
#include "client/client.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "server/server.h"
#include "tests/testing/shell.h"

namespace blindspot {
namespace {

using ::testing::HasSubstr;

constexpr char kOpenssl[] = "/usr/bin/openssl";

using testing::Quote;
using testing::ReadAll;
using testing::WriteAll;

// The extensions of each kind of certificate (an own config, so that the
// system's openssl.cnf does not matter).
constexpr char kOpensslConfig[] = R"([req]
distinguished_name = dn
prompt = no
[dn]
CN = blindspot test
[ca_ext]
basicConstraints = critical,CA:TRUE
keyUsage = critical,keyCertSign,cRLSign
subjectKeyIdentifier = hash
[server_ext]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature
extendedKeyUsage = serverAuth
subjectAltName = IP:127.0.0.1,DNS:localhost
authorityKeyIdentifier = keyid
[client_ext]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature
extendedKeyUsage = clientAuth
authorityKeyIdentifier = keyid
)";

// The certificates of the suite, made once.
class Pki {
 public:
  // Empty on success, else what failed (with openssl's output).
  std::string Make(const std::string& dir) {
    dir_ = dir;
    WriteAll(Path("openssl.cnf"), kOpensslConfig);
    if (std::string e = MakeCa("ca"); !e.empty()) return e;
    if (std::string e = MakeCa("rogue_ca"); !e.empty()) return e;
    if (std::string e = MakeLeaf("server", "localhost", "ca", "server_ext");
        !e.empty()) {
      return e;
    }
    if (std::string e = MakeLeaf("client", "uav1", "ca", "client_ext");
        !e.empty()) {
      return e;
    }
    return MakeLeaf("rogue_client", "uav1", "rogue_ca", "client_ext");
  }

  std::string Path(const std::string& name) const { return dir_ + "/" + name; }

 private:
  // Runs openssl with `args`; empty on success, else the command and its
  // output.
  std::string Openssl(const std::string& args) {
    const std::string log = Path("openssl.log");
    const std::string command = absl::StrCat(Quote(kOpenssl), " ", args, " >",
                                             Quote(log), " 2>&1 </dev/null");
    const int status = std::system(command.c_str());
    if (status != -1 && WIFEXITED(status) && WEXITSTATUS(status) == 0) {
      return "";
    }
    return absl::StrCat("failed (", status, "): ", command, "\n", ReadAll(log));
  }

  std::string KeyArgs(const std::string& name) {
    return absl::StrCat("-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 ",
                        "-nodes -keyout ", Quote(Path(name + ".key")));
  }

  std::string MakeCa(const std::string& name) {
    return Openssl(absl::StrCat("req -config ", Quote(Path("openssl.cnf")),
                                " -x509 -extensions ca_ext ", KeyArgs(name),
                                " -days 1 -subj ",
                                Quote("/CN=blindspot test " + name), " -out ",
                                Quote(Path(name + ".pem"))));
  }

  std::string MakeLeaf(const std::string& name, const std::string& common_name,
                       const std::string& ca, const std::string& extensions) {
    if (std::string e = Openssl(
            absl::StrCat("req -config ", Quote(Path("openssl.cnf")), " -new ",
                         KeyArgs(name), " -subj ", Quote("/CN=" + common_name),
                         " -out ", Quote(Path(name + ".csr"))));
        !e.empty()) {
      return e;
    }
    return Openssl(absl::StrCat(
        "x509 -req -in ", Quote(Path(name + ".csr")), " -CA ",
        Quote(Path(ca + ".pem")), " -CAkey ", Quote(Path(ca + ".key")),
        " -set_serial ", ++serial_, " -days 1 -extfile ",
        Quote(Path("openssl.cnf")), " -extensions ", extensions, " -out ",
        Quote(Path(name + ".pem"))));
  }

  std::string dir_;
  int serial_ = 1000;
};

class TlsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (access(kOpenssl, X_OK) != 0) return;
    // TempDir() ends in '/'.
    const std::string templ =
        ::testing::TempDir() + "blindspot_tls_test_XXXXXX";
    std::vector<char> buffer(templ.begin(), templ.end());
    buffer.push_back('\0');
    const char* made = mkdtemp(buffer.data());
    if (made == nullptr) {
      *make_error_ = "mkdtemp failed for " + templ;
      return;
    }
    *dir_ = made;
    *make_error_ = pki_->Make(*dir_);
  }
  static void TearDownTestSuite() {
    if (!dir_->empty()) {
      std::error_code ignored;
      std::filesystem::remove_all(*dir_, ignored);
    }
  }

  void SetUp() override {
    if (dir_->empty() && make_error_->empty()) {
      // scripts/install-deps.sh installs it: a machine without it is a
      // setup error, not a reason to test less.
      GTEST_FAIL() << kOpenssl
                   << " is not installed (scripts/install-deps.sh installs "
                      "it; apt-get install openssl)";
    }
    ASSERT_TRUE(make_error_->empty()) << *make_error_;
  }
  void TearDown() override {
    if (server_ != nullptr) server_->Shutdown(absl::Seconds(1)).IgnoreError();
  }

  static std::string Pem(const std::string& name) { return pki_->Path(name); }

  static server::ServerOptions TlsOptions(bool mutual) {
    server::ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    options.workers = 1;
    options.tls_cert_file = Pem("server.pem");
    options.tls_key_file = Pem("server.key");
    if (mutual) options.tls_client_ca_file = Pem("ca.pem");
    return options;
  }

  void Start(const server::ServerOptions& options) {
    absl::StatusOr<std::unique_ptr<server::PlannerServer>> s =
        server::PlannerServer::BuildAndStart(options);
    ASSERT_TRUE(s.ok()) << s.status();
    server_ = *std::move(s);
  }

  // A client of the server with `tls` (nullptr: plaintext), one attempt per
  // call.
  std::unique_ptr<Client> Connect(const TlsFiles* tls) {
    ClientOptions options;
    options.target = server_->address();
    options.max_attempts = 1;
    options.default_deadline = absl::Seconds(10);
    if (tls != nullptr) {
      absl::Status s = ConfigureTls(*tls, &options);
      EXPECT_TRUE(s.ok()) << s;
      if (!s.ok()) return nullptr;
    }
    absl::StatusOr<std::unique_ptr<Client>> client = Client::Connect(options);
    EXPECT_TRUE(client.ok()) << client.status();
    return client.ok() ? *std::move(client) : nullptr;
  }

  static TlsFiles Files(const std::string& ca, const std::string& client) {
    TlsFiles files;
    if (!ca.empty()) files.ca_file = Pem(ca + ".pem");
    if (!client.empty()) {
      files.cert_file = Pem(client + ".pem");
      files.key_file = Pem(client + ".key");
    }
    return files;
  }

  static v1::CreateVehicleRequest Create(const std::string& id) {
    v1::CreateVehicleRequest request;
    request.set_vehicle_id(id);
    return request;
  }

  // Health and CreateVehicle answer.
  void ExpectServed(Client& client, const std::string& vehicle_id) {
    absl::Status health = client.HealthCheck();
    EXPECT_TRUE(health.ok()) << health;
    absl::StatusOr<v1::CreateVehicleResponse> created =
        client.CreateVehicle(Create(vehicle_id));
    ASSERT_TRUE(created.ok()) << created.status();
    EXPECT_TRUE(created->created());
    absl::StatusOr<v1::ListVehiclesResponse> listed = client.ListVehicles();
    ASSERT_TRUE(listed.ok()) << listed.status();
    EXPECT_EQ(listed->vehicles_size(), server_->num_vehicles());
  }

  // Every call ends UNAVAILABLE and no vehicle appears.
  void ExpectRefused(Client& client) {
    const int before = server_->num_vehicles();
    absl::Status health = client.HealthCheck();
    EXPECT_EQ(health.code(), absl::StatusCode::kUnavailable) << health;
    absl::StatusOr<v1::CreateVehicleResponse> created =
        client.CreateVehicle(Create("intruder"));
    EXPECT_EQ(created.status().code(), absl::StatusCode::kUnavailable)
        << created.status();
    EXPECT_EQ(server_->num_vehicles(), before);
  }

  static inline Pki* pki_ = new Pki;
  static inline std::string* dir_ = new std::string;
  static inline std::string* make_error_ = new std::string;

  std::unique_ptr<server::PlannerServer> server_;
};

// ------------------------------------------------------------ server TLS

TEST_F(TlsTest, ClientWithTheCaIsServed) {
  Start(TlsOptions(/*mutual=*/false));
  const TlsFiles files = Files("ca", "");
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectServed(*client, "uav1");
  EXPECT_EQ(server_->num_vehicles(), 1);
}

TEST_F(TlsTest, ClientCertificateIsOptionalWithoutClientCa) {
  Start(TlsOptions(/*mutual=*/false));
  const TlsFiles files = Files("ca", "client");
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectServed(*client, "uav1");
}

TEST_F(TlsTest, PlaintextClientIsRefused) {
  Start(TlsOptions(/*mutual=*/false));
  std::unique_ptr<Client> client = Connect(nullptr);
  ASSERT_NE(client, nullptr);
  ExpectRefused(*client);
}

TEST_F(TlsTest, ClientThatDoesNotTrustTheServerRefusesIt) {
  Start(TlsOptions(/*mutual=*/false));
  const TlsFiles files = Files("rogue_ca", "");
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectRefused(*client);
}

TEST_F(TlsTest, ServerNameOverrideIsChecked) {
  Start(TlsOptions(/*mutual=*/false));
  TlsFiles files = Files("ca", "");
  files.server_name_override = "localhost";  // the certificate's DNS name
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectServed(*client, "uav1");

  files.server_name_override = "planner.example";  // not in the certificate
  std::unique_ptr<Client> wrong = Connect(&files);
  ASSERT_NE(wrong, nullptr);
  ExpectRefused(*wrong);
}

TEST_F(TlsTest, PlaintextServerRefusesTlsClient) {
  server::ServerOptions options;
  options.listen_address = "127.0.0.1:0";
  options.workers = 1;
  Start(options);
  const TlsFiles files = Files("ca", "");
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectRefused(*client);
}

// ------------------------------------------------------------ mutual TLS

TEST_F(TlsTest, MutualTlsServesClientWithCertificateOfTheCa) {
  Start(TlsOptions(/*mutual=*/true));
  const TlsFiles files = Files("ca", "client");
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectServed(*client, "uav1");
  EXPECT_EQ(server_->num_vehicles(), 1);
}

TEST_F(TlsTest, MutualTlsRefusesClientWithoutCertificate) {
  Start(TlsOptions(/*mutual=*/true));
  const TlsFiles files = Files("ca", "");
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectRefused(*client);
  EXPECT_EQ(server_->num_vehicles(), 0);
}

TEST_F(TlsTest, MutualTlsRefusesClientWithCertificateOfAnotherCa) {
  Start(TlsOptions(/*mutual=*/true));
  const TlsFiles files = Files("ca", "rogue_client");
  std::unique_ptr<Client> client = Connect(&files);
  ASSERT_NE(client, nullptr);
  ExpectRefused(*client);
  EXPECT_EQ(server_->num_vehicles(), 0);
}

TEST_F(TlsTest, MutualTlsRefusesPlaintextClient) {
  Start(TlsOptions(/*mutual=*/true));
  std::unique_ptr<Client> client = Connect(nullptr);
  ASSERT_NE(client, nullptr);
  ExpectRefused(*client);
}

TEST_F(TlsTest, MutualTlsRefusedClientDoesNotDisturbServedOne) {
  Start(TlsOptions(/*mutual=*/true));
  const TlsFiles good_files = Files("ca", "client");
  const TlsFiles bad_files = Files("ca", "rogue_client");
  std::unique_ptr<Client> good = Connect(&good_files);
  std::unique_ptr<Client> bad = Connect(&bad_files);
  ASSERT_NE(good, nullptr);
  ASSERT_NE(bad, nullptr);
  ExpectServed(*good, "uav1");
  ExpectRefused(*bad);
  ExpectServed(*good, "uav2");
  EXPECT_EQ(server_->num_vehicles(), 2);
}

// ------------------------------------------------------------ server options

TEST_F(TlsTest, HalfPairsAndClientCaWithoutCertificateAreInvalid) {
  struct Case {
    const char* cert;
    const char* key;
    const char* client_ca;
    const char* named;  // the option the message must name first
  };
  const Case cases[] = {
      {"server.pem", "", "", "tls_key_file is empty"},
      {"", "server.key", "", "tls_cert_file is empty"},
      {"", "", "ca.pem", "tls_client_ca_file"},
      {"server.pem", "", "ca.pem", "tls_key_file is empty"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.named);
    server::ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    if (*c.cert != '\0') options.tls_cert_file = Pem(c.cert);
    if (*c.key != '\0') options.tls_key_file = Pem(c.key);
    if (*c.client_ca != '\0') options.tls_client_ca_file = Pem(c.client_ca);
    absl::Status valid = server::ValidateServerOptions(options);
    EXPECT_EQ(valid.code(), absl::StatusCode::kInvalidArgument) << valid;
    EXPECT_THAT(valid.message(), HasSubstr(c.named));
    absl::StatusOr<std::unique_ptr<server::PlannerServer>> s =
        server::PlannerServer::BuildAndStart(options);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument)
        << s.status();
  }
  EXPECT_TRUE(server::ValidateServerOptions(TlsOptions(true)).ok());
  EXPECT_TRUE(server::ValidateServerOptions(TlsOptions(false)).ok());
}

TEST_F(TlsTest, MissingFilesAreNotFoundNamingOptionAndFile) {
  const std::string missing = Pem("no_such.pem");
  for (const char* option :
       {"tls_cert_file", "tls_key_file", "tls_client_ca_file"}) {
    SCOPED_TRACE(option);
    server::ServerOptions options = TlsOptions(/*mutual=*/true);
    if (std::string(option) == "tls_cert_file") options.tls_cert_file = missing;
    if (std::string(option) == "tls_key_file") options.tls_key_file = missing;
    if (std::string(option) == "tls_client_ca_file") {
      options.tls_client_ca_file = missing;
    }
    EXPECT_TRUE(server::ValidateServerOptions(options).ok());
    absl::StatusOr<std::unique_ptr<server::PlannerServer>> s =
        server::PlannerServer::BuildAndStart(options);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound) << s.status();
    EXPECT_THAT(s.status().message(), HasSubstr(option));
    EXPECT_THAT(s.status().message(), HasSubstr(missing));
  }
}

TEST_F(TlsTest, FilesWithoutPemAreInvalidNamingOptionAndFile) {
  const std::string garbage = Pem("garbage.pem");
  WriteAll(garbage, "not a certificate\n");
  struct Case {
    const char* option;
    std::string cert, key, client_ca;
  };
  const Case cases[] = {
      {"tls_cert_file", garbage, Pem("server.key"), ""},
      // A certificate where the key belongs.
      {"tls_key_file", Pem("server.pem"), Pem("server.pem"), ""},
      {"tls_client_ca_file", Pem("server.pem"), Pem("server.key"), garbage},
      // A directory.
      {"tls_cert_file", pki_->Path(""), Pem("server.key"), ""},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.option);
    server::ServerOptions options;
    options.listen_address = "127.0.0.1:0";
    options.tls_cert_file = c.cert;
    options.tls_key_file = c.key;
    options.tls_client_ca_file = c.client_ca;
    absl::StatusOr<std::unique_ptr<server::PlannerServer>> s =
        server::PlannerServer::BuildAndStart(options);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument)
        << s.status();
    EXPECT_THAT(s.status().message(), HasSubstr(c.option));
  }
}

TEST_F(TlsTest, KeyOfAnotherCertificateFailsTheBind) {
  server::ServerOptions options = TlsOptions(/*mutual=*/false);
  options.tls_key_file = Pem("client.key");
  absl::StatusOr<std::unique_ptr<server::PlannerServer>> s =
      server::PlannerServer::BuildAndStart(options);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kUnavailable) << s.status();
  EXPECT_THAT(s.status().message(), HasSubstr("tls_key_file"));
}

// ------------------------------------------------------------ client options

TEST_F(TlsTest, ClientTlsFilesAreCheckedWhenRead) {
  TlsFiles files = Files("ca", "");
  files.ca_file = Pem("no_such_ca.pem");
  absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> credentials =
      TlsChannelCredentials(files);
  EXPECT_EQ(credentials.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(credentials.status().message(), HasSubstr("ca_file"));
  EXPECT_THAT(credentials.status().message(), HasSubstr(files.ca_file));

  files = Files("ca", "client");
  files.key_file.clear();
  credentials = TlsChannelCredentials(files);
  EXPECT_EQ(credentials.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(credentials.status().message(), HasSubstr("key_file"));

  files = Files("ca", "client");
  files.cert_file.clear();
  credentials = TlsChannelCredentials(files);
  EXPECT_EQ(credentials.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(credentials.status().message(), HasSubstr("cert_file"));

  files = Files("ca", "client");
  files.key_file = Pem("client.pem");  // a certificate, not a key
  credentials = TlsChannelCredentials(files);
  EXPECT_EQ(credentials.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(credentials.status().message(), HasSubstr("key_file"));

  files = Files("ca", "client");
  files.server_name_override = "localhost";
  ClientOptions options;
  files.ca_file = Pem("no_such_ca.pem");
  EXPECT_EQ(ConfigureTls(files, &options).code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(options.credentials, nullptr);  // unchanged on error
  EXPECT_TRUE(options.ssl_target_name_override.empty());
  files.ca_file = Pem("ca.pem");
  ASSERT_TRUE(ConfigureTls(files, &options).ok());
  EXPECT_NE(options.credentials, nullptr);
  EXPECT_EQ(options.ssl_target_name_override, "localhost");

  EXPECT_TRUE(TlsChannelCredentials(Files("ca", "client")).ok());
}

TEST_F(TlsTest, NameOverrideWithoutCredentialsIsInvalid) {
  ClientOptions options;
  options.ssl_target_name_override = "localhost";
  absl::StatusOr<std::unique_ptr<Client>> client = Client::Connect(options);
  EXPECT_EQ(client.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(client.status().message(), HasSubstr("ssl_target_name_override"));
}

// ------------------------------------------------------------ blindspot-cli

#ifdef BLINDSPOT_CLI_PATH
using testing::CliResult;

CliResult RunCli(const std::string& target,
                 const std::vector<std::string>& args,
                 const std::string& err_path) {
  return testing::RunCli(BLINDSPOT_CLI_PATH, target, args, err_path);
}

TEST_F(TlsTest, CliTlsFlags) {
  Start(TlsOptions(/*mutual=*/true));
  const std::string err = pki_->Path("cli_stderr.txt");
  const std::string target = server_->address();
  CliResult r =
      RunCli(target,
             {"--tls_ca=" + Pem("ca.pem"), "--tls_cert=" + Pem("client.pem"),
              "--tls_key=" + Pem("client.key"), "create", "uav1"},
             err);
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(server_->num_vehicles(), 1);

  r = RunCli(target,
             {"--tls_ca=" + Pem("ca.pem"), "--tls_cert=" + Pem("client.pem"),
              "--tls_key=" + Pem("client.key"), "--tls_server_name=localhost",
              "health"},
             err);
  EXPECT_EQ(r.exit_code, 0) << r.err;

  // Without a client certificate: the call fails (exit 1, UNAVAILABLE).
  r = RunCli(target, {"--tls_ca=" + Pem("ca.pem"), "health"}, err);
  EXPECT_EQ(r.exit_code, 1) << r.out;
  EXPECT_THAT(r.err, HasSubstr("UNAVAILABLE"));

  // A file that is not there: a usage error naming it (exit 2).
  r = RunCli(target, {"--tls_ca=" + Pem("no_such_ca.pem"), "health"}, err);
  EXPECT_EQ(r.exit_code, 2) << r.out;
  EXPECT_THAT(r.err, HasSubstr("no_such_ca.pem"));

  r = RunCli(target, {"--tls_server_name=localhost", "health"}, err);
  EXPECT_EQ(r.exit_code, 2) << r.out;
  EXPECT_THAT(r.err, HasSubstr("--tls_server_name needs TLS"));
}
#endif  // BLINDSPOT_CLI_PATH

}  // namespace
}  // namespace blindspot
