# One image for every AMPS service. Installs with the same pins as `make` (constraints.txt).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md constraints.txt ./
COPY amps ./amps
COPY schemas ./schemas
COPY services ./services
COPY replay ./replay
COPY study ./study
RUN pip install --no-cache-dir -c constraints.txt .
ENTRYPOINT []
