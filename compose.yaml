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
#
# Every service has a healthcheck: the broker accepts the tracker's credentials; the
# others keep writing their JSON-lines log (gcs_tracker/tools/healthcheck.py): the
# tracker its status (--status-log), sim-vehicle its truth log, replay its targets log.
#
# A real vehicle: the profiles below are started only when named, so a plain `up` opens
# no MAVLink port and touches no device. Run the broker and one of them (no sim-vehicle,
# no replay; targets come from phones or trackers over MQTT):
#   docker compose --profile vehicle-udp up mosquitto tracker-udp
#     the tracker listens on UDP 14540 (PX4's offboard port), published on the host's
#     loopback: a MAVLink router on the companion computer (mavlink-router, MAVProxy
#     --out udp:127.0.0.1:14540) forwards the flight controller to it. To take a radio
#     or LAN link directly, publish on that interface's address instead of 127.0.0.1;
#     or use `network_mode: host` (then --link udpin:0.0.0.0:14540 listens on the host
#     itself and --mqtt mqtt://127.0.0.1:1883 reaches the broker's published port).
#   docker compose --profile vehicle-serial up mosquitto tracker-serial
#     the tracker opens the flight controller's serial port (/dev/ttyAMA0 at 921600 baud
#     on a Raspberry Pi; a USB link is /dev/ttyACM0): the device is passed in and the
#     container's user joins the dialout group that owns it. Change both lines for
#     another port.
# The tracker flies whatever vehicle answers on that link: a serial line reaches only the
# flight controller, and the UDP port is published where only the router can send to it.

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
    healthcheck:
      # the simulation loop runs: the truth log is flushed once per simulated second
      test: ["CMD", "python", "-m", "gcs_tracker.tools.healthcheck", "/data/vehicle.jsonl",
             "--max-age-s", "5"]
      interval: 5s
      timeout: 5s
      start_period: 20s
      retries: 3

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
    healthcheck: &tracker-health
      # the service loop runs: a status document every 1 / rates.status_hz (0.5 s)
      test: ["CMD", "python", "-m", "gcs_tracker.tools.healthcheck", "/data/status.jsonl",
             "--max-age-s", "5"]
      interval: 5s
      timeout: 5s
      start_period: 60s
      retries: 3
    depends_on:
      mosquitto:
        condition: service_healthy
      sim-vehicle:
        condition: service_healthy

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
    healthcheck:
      # fixes go out: the targets log gets a line per target and fix epoch (after the delay)
      test: ["CMD", "python", "-m", "gcs_tracker.tools.healthcheck", "/data/targets.jsonl",
             "--max-age-s", "5"]
      interval: 5s
      timeout: 5s
      start_period: 60s
      retries: 3
    depends_on:
      mosquitto:
        condition: service_healthy
      tracker:
        condition: service_started

  # ---- a real vehicle (profiles: started only when named, see the top of this file)
  tracker-udp:
    <<: *image
    profiles: ["vehicle-udp"]
    volumes:
      - data:/data
      - ./secrets/mqtt/tracker.password:/run/secrets/mqtt-password:ro
    ports:
      - "127.0.0.1:14540:14540/udp"  # MAVLink from the router on this host only
    command:
      - "--link"
      - "udpin:0.0.0.0:14540"
      - "--mqtt"
      - "mqtt://mosquitto:1883"
      - "--mqtt-username"
      - "tracker"
      - "--mqtt-password-file"
      - "/run/secrets/mqtt-password"
      - "--config"
      - "/app/config/default.toml"
      - "--set"
      - "origin.mode=home"  # the vehicle's home is the geodetic origin
      - "--status-log"
      - "/data/status.jsonl"
    healthcheck: *tracker-health
    depends_on:
      mosquitto:
        condition: service_healthy

  tracker-serial:
    <<: *image
    profiles: ["vehicle-serial"]
    volumes:
      - data:/data
      - ./secrets/mqtt/tracker.password:/run/secrets/mqtt-password:ro
    devices:
      - "/dev/ttyAMA0:/dev/ttyAMA0"
    group_add:
      - dialout
    command:
      - "--link"
      - "/dev/ttyAMA0:921600"
      - "--mqtt"
      - "mqtt://mosquitto:1883"
      - "--mqtt-username"
      - "tracker"
      - "--mqtt-password-file"
      - "/run/secrets/mqtt-password"
      - "--config"
      - "/app/config/default.toml"
      - "--set"
      - "origin.mode=home"  # the vehicle's home is the geodetic origin
      - "--status-log"
      - "/data/status.jsonl"
    healthcheck: *tracker-health
    depends_on:
      mosquitto:
        condition: service_healthy

volumes:
  data: {}
