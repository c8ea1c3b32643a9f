# gcs-tracker: the tracker service, the replayer and the simulated hexcopter in one image.
#   docker build -t gcs-tracker .
#   docker compose up        (compose.yaml: mosquitto, sim-vehicle, tracker, replay)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OPENBLAS_NUM_THREADS=1

# an unprivileged user owns nothing but its home and the data directory
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin tracker \
    && mkdir /data && chown tracker:tracker /data

WORKDIR /app
COPY pyproject.toml README.md LICENSE ./
COPY gcs_tracker ./gcs_tracker
COPY sim_vehicle ./sim_vehicle
COPY config ./config
COPY data ./data
RUN pip install . && rm -rf build *.egg-info
# the installed package lives in site-packages, away from /app/data: name the traces folder
ENV GCS_TRACKER_TRACES=/app/data/traces

USER tracker
VOLUME ["/data"]
# the tracker by default; compose overrides the entrypoint for sim-vehicle
ENTRYPOINT ["gcs-tracker"]
CMD ["--config", "/app/config/default.toml", "--help"]
