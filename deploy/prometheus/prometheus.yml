# Scraped over the host's loopback (every service uses host networking and binds 127.0.0.1).
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - /etc/prometheus/alerts.yml

scrape_configs:
  - job_name: case-service
    static_configs:
      - targets: ["127.0.0.1:8000"]
  - job_name: render-service
    static_configs:
      - targets: ["127.0.0.1:8100"]
  - job_name: gpu
    static_configs:
      - targets: ["127.0.0.1:9400"]
