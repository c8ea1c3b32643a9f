# gcs-tracker: the tracker service, the replayer and the simulated hexcopter in one image,
# with both MAVLink backends (pymavlink, and MAVSDK with its bundled mavsdk_server).
#   docker build -t gcs-tracker .
#   docker compose up        (compose.yaml: mosquitto, sim-vehicle, tracker, replay)
# Dependencies are installed at the versions in constraints.txt (scripts/lock.sh writes it
# from a resolved install), so a rebuild next year gets the same ones.
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OPENBLAS_NUM_THREADS=1

# an unprivileged user owns nothing but its home and the data directory
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin tracker \
    && mkdir /data && chown tracker:tracker /data

WORKDIR /app
COPY pyproject.toml README.md LICENSE constraints.txt ./
COPY gcs_tracker ./gcs_tracker
COPY sim_vehicle ./sim_vehicle
COPY config ./config
COPY data ./data
RUN pip install --constraint constraints.txt ".[mavsdk]" && rm -rf build *.egg-info \
    && python -c "import gcs_tracker.service.adapters.mavsdk.link, pymavlink.mavutil"
# (the import loads MAVSDK's libcmavsdk.so: the build fails if the image cannot run it)
# the installed package lives in site-packages, away from /app/data: name the traces folder
ENV GCS_TRACKER_TRACES=/app/data/traces

USER tracker
VOLUME ["/data"]
# the tracker by default; compose overrides the entrypoint for sim-vehicle
ENTRYPOINT ["gcs-tracker"]
CMD ["--config", "/app/config/default.toml", "--help"]
