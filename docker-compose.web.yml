# Be the teacher in docker-compose: the teacher as a web page, published on this machine only.
#   docker-compose -f docker-compose.yml -f docker-compose.web.yml up --exit-code-from recorder
#   docker-compose logs teacher | grep "teach at"     # the page's URL with its token (port 8080 here)
# Every service runs the session with `--teacher web` (a session setting they must agree on); the
# teacher serves the page on all of its container's interfaces, published on 127.0.0.1:8080. While
# the person is away (80 of the 100 episodes of the default schedule) the robot runs at full speed
# (`--away-pace false`; the study keeps a watched step's pace instead).
services:
  recorder:
    command: ["amps", "service", "recorder", "--session", "compose", "--teacher", "web", "--record", "/recordings/compose.mcap",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/recorder.json5"]
  environment:
    command: ["amps", "service", "environment", "--session", "compose", "--teacher", "web",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/environment.json5"]
  attention:
    command: ["amps", "service", "attention", "--session", "compose", "--teacher", "web",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/attention.json5"]
  teacher:
    command: ["amps", "service", "teacher", "--session", "compose", "--teacher", "web", "--away-pace", "false",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/teacher.json5",
              "--web-host", "0.0.0.0", "--web-port", "8080"]
    ports:
      - "127.0.0.1:${AMPS_WEB_PORT:-8080}:8080"
  learner:
    command: ["amps", "service", "learner", "--session", "compose", "--teacher", "web",
              "--connect", "tcp/router:7447", "--config", "/run/secrets/learner.json5"]
