# ingress-nginx sends every request bound to a dataset to one pod by consistent hashing of the dataset id
# ($dataset_id, defined by the map in ingress-nginx-configmap.yaml), so each dataset stays resident on one pod.
apiVersion: networking.k8s.io/v1
kind: Ingress
metadata:
  name: spectravol
  labels:
    app.kubernetes.io/name: spectravol
  annotations:
    nginx.ingress.kubernetes.io/upstream-hash-by: "$dataset_id"
    # Uploads: the server's --max-upload-bytes decides; streamed, not buffered.
    nginx.ingress.kubernetes.io/proxy-body-size: "0"
    nginx.ingress.kubernetes.io/proxy-request-buffering: "off"
    nginx.ingress.kubernetes.io/proxy-read-timeout: "600"
    nginx.ingress.kubernetes.io/proxy-send-timeout: "600"
spec:
  ingressClassName: nginx
  rules:
    - host: spectravol.example.com
      http:
        paths:
          - path: /
            pathType: Prefix
            backend:
              service:
                name: spectravol
                port:
                  name: http
