# Merge into the ingress-nginx controller's ConfigMap (its name and namespace depend on how the controller was
# installed; these are the Helm chart's defaults). The map gives the dataset id without reading the body: from the
# raw path (/api/v1/datasets/{id}, /api/v1/datasets/{id}/render) or GET /api/v1/render's ?dataset=; empty for the
# rest. The same map as docker/nginx/nginx.conf.
apiVersion: v1
kind: ConfigMap
metadata:
  name: ingress-nginx-controller
  namespace: ingress-nginx
data:
  # A ConfigMap key, not a snippet annotation: allow-snippet-annotations (off by default since controller 1.9)
  # does not gate it.
  http-snippet: |
    map $request_uri $spectravol_dataset_from_path {
        "~^/api/v1/datasets/(?<ds>[^/?]+)" $ds;
        default "";
    }
    map $spectravol_dataset_from_path $dataset_id {
        "" $arg_dataset;
        default $spectravol_dataset_from_path;
    }
