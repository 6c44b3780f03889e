# The AMPS services as containers around the official Zenoh router, authenticated and access
# controlled. Make the credentials once (they stay on this machine, deploy/keys/ is not in git):
#   make compose-keys      # amps keys deploy/keys --session compose ...
#   docker-compose up --abort-on-container-exit
# Each service runs the same `amps service ...` command line as `amps up` (tests check it); only
# the bus flags differ: here every service is a client of the router container, with its own
# user and password in a secret (a 0600 file mounted at /run/secrets/NAME, never on a command line).
x-amps: &amps
  build: .
  image: amps:latest
  depends_on: [router]
  restart: "no"

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/run/secrets/zenoh-router"]
    secrets: [zenoh-router, zenoh-users]
    ports:
      - "127.0.0.1:7447:7447"  # this machine only; for other hosts, TLS (README, "Across hosts")

  recorder:
    <<: *amps
    command: ["amps", "service", "recorder", "--session", "compose", "--record", "/recordings/compose.mcap",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/recorder"]
    secrets: [recorder]
    volumes:
      - ./recordings:/recordings

  environment:
    <<: *amps
    command: ["amps", "service", "environment", "--session", "compose",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/environment"]
    secrets: [environment]

  attention:
    <<: *amps
    command: ["amps", "service", "attention", "--session", "compose",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/attention"]
    secrets: [attention]

  teacher:
    <<: *amps
    command: ["amps", "service", "teacher", "--session", "compose",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/teacher"]
    secrets: [teacher]

  learner:
    <<: *amps
    command: ["amps", "service", "learner", "--session", "compose",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/learner"]
    secrets: [learner]

# Written by `make compose-keys`: the router's config (users, access control for session
# "compose") and dictionary, and one client config per service.
secrets:
  zenoh-router: {file: ./deploy/keys/router.json5}
  zenoh-users: {file: ./deploy/keys/users.txt}
  recorder: {file: ./deploy/keys/compose/recorder.json5}
  environment: {file: ./deploy/keys/compose/environment.json5}
  attention: {file: ./deploy/keys/compose/attention.json5}
  teacher: {file: ./deploy/keys/compose/teacher.json5}
  learner: {file: ./deploy/keys/compose/learner.json5}
