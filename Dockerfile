# One image for every AMPS service.
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY amps ./amps
COPY schemas ./schemas
COPY services ./services
COPY replay ./replay
RUN pip install --no-cache-dir .
ENTRYPOINT []
