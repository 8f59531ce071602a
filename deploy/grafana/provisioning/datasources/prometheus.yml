# Provisioned at Grafana's start; the dashboards refer to this datasource by its uid.
apiVersion: 1

datasources:
  - name: Prometheus
    uid: a2cper-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 5s  # Prometheus' scrape_interval (deploy/prometheus.yml)
