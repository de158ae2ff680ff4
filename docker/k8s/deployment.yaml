apiVersion: apps/v1
kind: Deployment
metadata:
  name: spectravol
  labels:
    app.kubernetes.io/name: spectravol
spec:
  replicas: 3
  selector:
    matchLabels:
      app.kubernetes.io/name: spectravol
  template:
    metadata:
      labels:
        app.kubernetes.io/name: spectravol
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      # The server's own shutdown deadline is 7 s (SPECTRAVOL_SHUTDOWN_TIMEOUT_S in the image).
      terminationGracePeriodSeconds: 15
      containers:
        - name: spectravol
          # Built with scripts/docker-build (or docker build -f docker/Dockerfile .) and pushed to your registry.
          image: registry.example.com/spectravol:0.1.0
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
          env:
            # X-Served-By names the pod.
            - name: SPECTRAVOL_SERVED_BY
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            # The NVIDIA device plugin exposes the GPU; Vulkan needs the graphics capability.
            - name: NVIDIA_DRIVER_CAPABILITIES
              value: graphics,compute,utility
            - name: SPECTRAVOL_MEMORY_BUDGET_MIB
              value: "8192"
            # The Ingress's host (ingress.yaml): other names are 403 host_not_allowed (localhost and IP
            # addresses, which the probes use, always pass).
            - name: SPECTRAVOL_ALLOWED_HOSTS
              value: spectravol.example.com
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 12Gi
              nvidia.com/gpu: 1
          volumeMounts:
            - name: store
              mountPath: /var/lib/spectravol
            - name: data
              mountPath: /data
              readOnly: true
          startupProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 2
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          readinessProbe:
            httpGet:
              path: /health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
      volumes:
        - name: store
          persistentVolumeClaim:
            claimName: spectravol-store
        # Volume files served as datasets `file:<path>`; replace with your own read-only volume.
        - name: data
          emptyDir: {}
