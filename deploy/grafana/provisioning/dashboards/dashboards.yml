# Loads every dashboard JSON mounted at /etc/grafana/dashboards (deploy/grafana/dashboards/).
apiVersion: 1

providers:
  - name: a2cper
    folder: A2CPER
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /etc/grafana/dashboards
      foldersFromFilesStructure: false
