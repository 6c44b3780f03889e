# The AMPS services as containers around the official Zenoh router.
#   docker-compose up --abort-on-container-exit
# Each service runs the same `amps service ...` command line as `amps up` (tests check it);
# only the bus flags differ: here every service connects to the router container.
x-amps: &amps
  build: .
  image: amps:latest
  depends_on: [router]
  restart: "no"

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh-router.json5:/zenoh/router.json5:ro
    ports:
      - "7447:7447"

  recorder:
    <<: *amps
    command: ["amps", "service", "recorder", "--session", "compose", "--record", "/recordings/compose.mcap",
              "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:0"]
    volumes:
      - ./recordings:/recordings

  environment:
    <<: *amps
    command: ["amps", "service", "environment", "--session", "compose",
              "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:0"]

  attention:
    <<: *amps
    command: ["amps", "service", "attention", "--session", "compose",
              "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:0"]

  teacher:
    <<: *amps
    command: ["amps", "service", "teacher", "--session", "compose",
              "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:0"]

  learner:
    <<: *amps
    command: ["amps", "service", "learner", "--session", "compose",
              "--connect", "tcp/router:7447", "--listen", "tcp/0.0.0.0:0"]
