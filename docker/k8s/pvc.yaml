# The dataset store, shared by every replica (ReadWriteMany: NFS, CephFS, Azure Files, EFS, ...). Uploads are
# written there before they are acknowledged, and a replica finds the others' uploads there by id.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: spectravol-store
  labels:
    app.kubernetes.io/name: spectravol
spec:
  accessModes:
    - ReadWriteMany
  resources:
    requests:
      storage: 50Gi
  # storageClassName: nfs-client
