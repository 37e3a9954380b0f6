# The Actor and three Sensors as containers on one compose network, with mutual TLS and
# access control (deploy/security/*.json5). From the repository root:
#
#   deploy/tls/make_certs.sh deploy/tls/out actor sensor-1 sensor-2 sensor-3
#   sudo chown 10001 deploy/tls/out/*.key    # the containers run as uid 10001
#   mkdir -p runs/compose && sudo chown 10001 runs/compose
#   podman-compose -f deploy/compose.yaml up --build        # or: docker compose -f ...
#
# Sensors dial tls/actor:7447 (deploy/security/sensor.json5): "actor" is the service name
# here and a SAN of the Actor's certificate (make_certs.sh always adds DNS:<name>). Each
# Sensor gets its own certificate mounted as /etc/tde/tls/sensor.crt; its CN sensor-<id>
# is what the Actor's access control lets publish on s/<id>, and nothing else.
# Relative paths are relative to this file (deploy/). Three variables override the
# defaults (`make container-test` sets them to its own throwaway image and folders):
#   TDE_IMAGE (localhost/tde:latest), TDE_TLS (./tls/out), TDE_RUNS (../runs/compose).
name: tde

x-tde: &tde
  image: ${TDE_IMAGE:-localhost/tde:latest}
  build:
    context: ..
    dockerfile: deploy/Containerfile
  restart: "no"
  stop_signal: SIGTERM
  stop_grace_period: 15s

services:
  actor:
    <<: *tde
    hostname: actor
    # Published so that Sensors on other machines can dial tls/<this host>:7447
    # (docs/deployment.md); the Sensors here reach it on the compose network.
    ports: ["7447:7447"]
    command: [actor, --config, /etc/tde/mission.toml,
              --zenoh-config, /etc/tde/zenoh/actor.json5, --out, /var/lib/tde/run]
    volumes:
      - &mission ./mission.toml:/etc/tde/mission.toml:ro
      - &zenoh ./security:/etc/tde/zenoh:ro
      - &ca ${TDE_TLS:-./tls/out}/ca.crt:/etc/tde/tls/ca.crt:ro
      - ${TDE_TLS:-./tls/out}/actor.crt:/etc/tde/tls/actor.crt:ro
      - ${TDE_TLS:-./tls/out}/actor.key:/etc/tde/tls/actor.key:ro
      - ${TDE_RUNS:-../runs/compose}:/var/lib/tde/run

  sensor-1:
    <<: *tde
    hostname: sensor-1
    command: [sensor, --id, "1", --config, /etc/tde/mission.toml,
              --zenoh-config, /etc/tde/zenoh/sensor.json5]
    volumes:
      - *mission
      - *zenoh
      - *ca
      - ${TDE_TLS:-./tls/out}/sensor-1.crt:/etc/tde/tls/sensor.crt:ro
      - ${TDE_TLS:-./tls/out}/sensor-1.key:/etc/tde/tls/sensor.key:ro

  sensor-2:
    <<: *tde
    hostname: sensor-2
    command: [sensor, --id, "2", --config, /etc/tde/mission.toml,
              --zenoh-config, /etc/tde/zenoh/sensor.json5]
    volumes:
      - *mission
      - *zenoh
      - *ca
      - ${TDE_TLS:-./tls/out}/sensor-2.crt:/etc/tde/tls/sensor.crt:ro
      - ${TDE_TLS:-./tls/out}/sensor-2.key:/etc/tde/tls/sensor.key:ro

  sensor-3:
    <<: *tde
    hostname: sensor-3
    command: [sensor, --id, "3", --config, /etc/tde/mission.toml,
              --zenoh-config, /etc/tde/zenoh/sensor.json5]
    volumes:
      - *mission
      - *zenoh
      - *ca
      - ${TDE_TLS:-./tls/out}/sensor-3.crt:/etc/tde/tls/sensor.crt:ro
      - ${TDE_TLS:-./tls/out}/sensor-3.key:/etc/tde/tls/sensor.key:ro
