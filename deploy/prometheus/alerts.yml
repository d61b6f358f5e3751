groups:
  - name: stereotax
    rules:
      - alert: StereotaxServiceDown
        expr: up{job=~"case-service|render-service"} == 0
        for: 2m
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.job }} does not answer /metrics"
      - alert: StereotaxRedisDown
        expr: min by (job) (stereotax_redis_up) == 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "{{ $labels.job }} cannot reach Redis: no logins, no new sessions, no imports"
      - alert: StereotaxFrameTimeHigh
        expr: histogram_quantile(0.99, sum by (le) (rate(stereotax_frame_render_seconds_bucket[5m]))) > 0.040
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "render p99 {{ $value | humanizeDuration }} over 40 ms for 10 min: too many sessions for the GPU, or a slow case"
      - alert: StereotaxPoseToFrameHigh
        expr: histogram_quantile(0.99, sum by (le) (rate(stereotax_pose_to_send_seconds_bucket[5m]))) > 0.050
        for: 10m
        labels: {severity: warning}
        annotations:
          summary: "pose → frame sent p99 {{ $value | humanizeDuration }} over 50 ms for 10 min"
      - alert: StereotaxFramesDropped
        expr: sum by (reason) (rate(stereotax_frames_dropped_total[5m])) > 0.2
        for: 5m
        labels: {severity: warning}
        annotations:
          summary: "{{ $value | humanize }} frames/s dropped ({{ $labels.reason }})"
      - alert: StereotaxWorkerRestarts
        expr: changes(stereotax_worker_restarts[15m]) > 0
        labels: {severity: warning}
        annotations:
          summary: "a render worker process restarted (crash or hang); see the render service's log"
      - alert: StereotaxNoRenderWorker
        expr: stereotax_workers_alive == 0
        for: 1m
        labels: {severity: critical}
        annotations:
          summary: "no render worker is running: nothing can stream"
      - alert: StereotaxImportsFailing
        expr: sum(increase(stereotax_imports_total{result="failed"}[1h])) > 0
        labels: {severity: warning}
        annotations:
          summary: "imports failed (not refused: a server-side error) in the last hour"
