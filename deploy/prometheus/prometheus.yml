# What the compose profile `monitoring` scrapes: every warpzone component's /metrics on the
# compose network (ports as in deploy/docker-compose.yml). Actors are found through Docker's
# DNS, which answers the service name with every container's address, so
# `--scale actor=N` needs no change here.
global:
  scrape_interval: 5s
  scrape_timeout: 4s

scrape_configs:
  - job_name: replay-server
    static_configs:
      - targets: ["replay-server:9101"]
  - job_name: learner
    static_configs:
      - targets: ["learner:9102"]
  - job_name: actor
    dns_sd_configs:
      - names: ["actor"]
        type: A
        port: 9103
        refresh_interval: 10s
  - job_name: evaluator
    static_configs:
      - targets: ["evaluator:9104"]
