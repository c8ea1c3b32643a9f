# The whole loop in containers: broker, simulated hexcopter, tracker, replayed targets.
#   docker compose up --build        (or Debian's docker-compose 1.29: docker-compose up)
# Truth logs land in the "data" volume (/data/vehicle.jsonl, /data/targets.jsonl); score
# them with: docker compose run --rm tracker score --vehicle-log /data/vehicle.jsonl \
#   --targets-log /data/targets.jsonl
# Everything runs in real time (--speed 1): all peers share the wall clock.
# The broker authenticates every client. Generate the credentials first (never commit them):
#   python -m gcs_tracker.tools.broker_auth --out secrets/mqtt
# (a hashed passwd for Mosquitto and tracker.password, replay.password for the clients); the
# ACL is config/mosquitto.acl. The broker is published on the host's loopback only.

x-image: &image
  build: .
  image: gcs-tracker:latest
  volumes:
    - data:/data
  restart: "no"

services:
  mosquitto:
    image: eclipse-mosquitto:2
    # config/mosquitto.conf: listener on 1883, authenticated clients only, the ACL, TCP_NODELAY
    command: ["mosquitto", "-c", "/mosquitto/config/gcs-tracker.conf"]
    volumes:
      - ./config/mosquitto.conf:/mosquitto/config/gcs-tracker.conf:ro
      - ./config/mosquitto.acl:/mosquitto/config/gcs-tracker.acl:ro
      - ./secrets/mqtt/passwd:/mosquitto/config/passwd:ro
      - ./secrets/mqtt/tracker.password:/run/secrets/mqtt-password:ro
    ports:
      - "127.0.0.1:1883:1883"
    healthcheck:
      # healthy once it accepts the tracker's credentials (the ACL drops this message)
      test: ["CMD-SHELL", "mosquitto_pub -h 127.0.0.1 -u tracker -P \"$$(cat /run/secrets/mqtt-password)\" -t healthcheck -m ok"]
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
    volumes:
      - data:/data
      - ./secrets/mqtt/tracker.password:/run/secrets/mqtt-password:ro
    command:
      - "--link"
      - "udpout:sim-vehicle:14550"
      - "--mqtt"
      - "mqtt://mosquitto:1883"
      - "--mqtt-username"
      - "tracker"
      - "--mqtt-password-file"
      - "/run/secrets/mqtt-password"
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
    volumes:
      - data:/data
      - ./secrets/mqtt/replay.password:/run/secrets/mqtt-password:ro
    command:
      - "replay"
      - "--scenario"
      - "walk"
      - "--seed"
      - "0"
      - "--mqtt"
      - "mqtt://mosquitto:1883"
      - "--mqtt-username"
      - "replay"
      - "--mqtt-password-file"
      - "/run/secrets/mqtt-password"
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
