apiVersion: v1
kind: Service
metadata:
  name: spectravol
  labels:
    app.kubernetes.io/name: spectravol
spec:
  selector:
    app.kubernetes.io/name: spectravol
  ports:
    - name: http
      port: 8080
      targetPort: http
