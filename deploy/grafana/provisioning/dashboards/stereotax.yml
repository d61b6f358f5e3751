apiVersion: 1
providers:
  - name: stereotax
    folder: Stereotax
    type: file
    disableDeletion: true
    options:
      path: /var/lib/grafana/dashboards
