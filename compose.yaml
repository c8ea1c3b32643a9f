# The whole loop in containers: broker, simulated hexcopter, tracker, replayed targets.
#   docker compose up --build        (or Debian's docker-compose 1.29: docker-compose up)
# Truth logs land in the "data" volume (/data/vehicle.jsonl, /data/targets.jsonl); score
# them with: docker compose run --rm tracker score --vehicle-log /data/vehicle.jsonl \
#   --targets-log /data/targets.jsonl
# Everything runs in real time (--speed 1): all peers share the wall clock.

x-image: &image
  build: .
  image: gcs-tracker:latest
  volumes:
    - data:/data
  restart: "no"

services:
  mosquitto:
    image: eclipse-mosquitto:2
    # config/mosquitto.conf: listener on 1883, anonymous clients allowed, TCP_NODELAY
    command: ["mosquitto", "-c", "/mosquitto/config/gcs-tracker.conf"]
    volumes:
      - ./config/mosquitto.conf:/mosquitto/config/gcs-tracker.conf:ro
    ports:
      - "1883:1883"
    healthcheck:
      test: ["CMD", "mosquitto_pub", "-h", "127.0.0.1", "-t", "healthcheck", "-m", "ok"]
      interval: 5s
      timeout: 5s
      retries: 10

  sim-vehicle:
    <<: *image
    entrypoint: ["sim-vehicle"]
    command: ["--link", "udpin:0.0.0.0:14550", "--speed", "1", "--log", "/data/vehicle.jsonl",
              "--takeoff-alt", "30"]  # = the tracker's altitude.start_alt_m

  tracker:
    <<: *image
    command:
      - "--link"
      - "udp:sim-vehicle:14550"
      - "--mqtt"
      - "mqtt://mosquitto:1883"
      - "--config"
      - "/app/config/default.toml"
      - "--set"
      - "origin.mode=home"
      - "--status-log"
      - "/data/status.jsonl"
    depends_on:
      mosquitto:
        condition: service_healthy
      sim-vehicle:
        condition: service_started

  replay:
    <<: *image
    command:
      - "replay"
      - "--scenario"
      - "walk"
      - "--seed"
      - "0"
      - "--mqtt"
      - "mqtt://mosquitto:1883"
      - "--targets-log"
      - "/data/targets.jsonl"
      - "--start-delay-s"
      - "30"
      - "--source"
      - "synthetic"
      - "-v"
    depends_on:
      mosquitto:
        condition: service_healthy
      tracker:
        condition: service_started

volumes:
  data: {}
