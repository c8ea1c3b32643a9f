"""Publish N fixes of made-up target ids as fast as one paho client can (a separate process).

``python tests/mqtt_flood.py HOST PORT N T_GPS_S LAT LON``: QoS 0, ids ``fake-0`` ...
``fake-{N-1}`` (none on the test's allow-list), then waits for the client's queue to
drain and prints the wall time taken.
"""

from __future__ import annotations

import json
import sys
import time

import paho.mqtt.client as mqtt


def main(argv: list[str]) -> int:
    host, port, n, t_s, lat, lon = argv[0], int(argv[1]), int(argv[2]), *map(float, argv[3:6])
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="flood")
    client.max_queued_messages_set(0)
    client.connect(host, port)
    client.loop_start()
    t0 = time.monotonic()
    info = None
    for k in range(int(n)):
        body = {"v": 1, "lat_deg": lat + 1e-6 * (k % 100), "lon_deg": lon, "t_gps_s": t_s}
        info = client.publish(f"gcs-tracker/targets/fake-{k}/fix", json.dumps(body), qos=0)
    if info is not None:
        info.wait_for_publish(timeout=120.0)
    print(f"{time.monotonic() - t0:.3f}", flush=True)
    client.loop_stop()
    client.disconnect()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
