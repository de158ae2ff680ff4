//! The hand-written OpenAPI 3 document served at `/api/v1/openapi.json`. Tests check it against the router's
//! routes, the request structs' fields and the render query parameters.

use axum::Json;
use serde_json::{json, Value};

fn error_response(description: &str) -> Value {
    json!({ "description": description, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } })
}

fn query_param(name: &str, schema: Value, required: bool, description: &str) -> Value {
    json!({ "name": name, "in": "query", "required": required, "schema": schema, "description": description })
}

fn vec3_csv() -> Value {
    json!({ "type": "string", "pattern": "^[^,]+,[^,]+,[^,]+$", "description": "x,y,z" })
}

pub fn document() -> Value {
    let num = json!({ "type": "number" });
    let vec3 = json!({ "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3 });
    let mut render_query = vec![
        query_param("dataset", json!({ "type": "string" }), true, "dataset id"),
        query_param("width", json!({ "type": "integer", "minimum": 1 }), true, "pixels"),
        query_param("height", json!({ "type": "integer", "minimum": 1 }), true, "pixels"),
        query_param(
            "azimuth",
            num.clone(),
            false,
            "orbit azimuth in degrees (camera.azimuth_deg)",
        ),
        query_param("elevation", num.clone(), false, "orbit elevation in degrees, (-90, 90)"),
        query_param(
            "distance",
            num.clone(),
            false,
            "orbit distance in multiples of the volume's largest side, > 0 (default 2.5)",
        ),
        query_param("target", vec3_csv(), false, "orbit or look-at target"),
        query_param(
            "eye",
            vec3_csv(),
            false,
            "look-at eye (selects the look-at camera; needs target and up)",
        ),
        query_param("up", vec3_csv(), false, "look-at up vector"),
        query_param("fov", num.clone(), false, "vertical field of view in degrees, (0, 180)"),
        query_param(
            "orthographic",
            json!({ "type": "boolean" }),
            false,
            "orthographic projection",
        ),
        query_param("mode", json!({ "$ref": "#/components/schemas/RenderMode" }), false, ""),
        query_param(
            "step",
            num.clone(),
            false,
            "step in units of the smallest voxel spacing, (0, 16]",
        ),
        query_param(
            "bands",
            json!({ "type": "integer", "minimum": 1, "maximum": 64 }),
            false,
            "",
        ),
        query_param(
            "renderer",
            json!({ "$ref": "#/components/schemas/Renderer" }),
            false,
            "",
        ),
        query_param("shading", json!({ "type": "boolean" }), false, ""),
        query_param(
            "gradient",
            json!({ "$ref": "#/components/schemas/Gradient" }),
            false,
            "",
        ),
        query_param("precomputed_gradients", json!({ "type": "boolean" }), false, ""),
        query_param(
            "transfer_function",
            json!({ "type": "string" }),
            false,
            "TransferFunction as JSON",
        ),
        query_param("preset", json!({ "type": "string" }), false, PRESET_DOC),
        query_param(
            "materials",
            json!({ "type": "string" }),
            false,
            &format!("Materials as JSON; {MATERIALS_DOC}"),
        ),
        query_param(
            "background",
            json!({ "type": "string" }),
            false,
            "r,g,b (linear) or squares|checker|white|black",
        ),
        query_param(
            "max_reflections",
            json!({ "type": "integer", "minimum": 0, "maximum": 32 }),
            false,
            "",
        ),
        query_param(
            "dispersion_tolerance",
            json!({ "type": "number", "minimum": 0, "maximum": 16, "default": 0.5 }),
            false,
            DISPERSION_TOLERANCE_DOC,
        ),
        query_param(
            "km_sampling",
            json!({ "type": "string", "enum": ["preintegrated", "point"], "default": "preintegrated" }),
            false,
            KM_SAMPLING_DOC,
        ),
        query_param(
            "km_composition",
            json!({ "type": "string", "enum": ["exact", "paper"], "default": "exact" }),
            false,
            KM_COMPOSITION_DOC,
        ),
        query_param(
            "filtering",
            json!({ "type": "string", "enum": ["exact", "hardware"], "default": "exact" }),
            false,
            FILTERING_DOC,
        ),
        query_param(
            "format",
            json!({ "$ref": "#/components/schemas/OutputFormat" }),
            false,
            FORMAT_DOC,
        ),
        query_param(
            "quality",
            json!({ "type": "integer", "minimum": 1, "maximum": 100, "default": 85 }),
            false,
            QUALITY_DOC,
        ),
        query_param(
            "style",
            json!({ "$ref": "#/components/schemas/RenderStyle" }),
            false,
            STYLE_DOC,
        ),
        query_param(
            "isosurfaces",
            json!({ "type": "string" }),
            false,
            "JSON array of Isosurface (see the POST body)",
        ),
        query_param(
            "lighting",
            json!({ "type": "string" }),
            false,
            "JSON Lighting object (see the POST body)",
        ),
    ];
    render_query.push(if_none_match_param());
    let binary = json!({ "schema": { "type": "string", "format": "binary" } });
    let validators = json!({
        "ETag": { "schema": { "type": "string" }, "description": ETAG_DOC },
        "Cache-Control": { "schema": { "type": "string" }, "description": CACHE_CONTROL_DOC }
    });
    let mut frame_headers = json!({
        "X-Render-Time-Ms": { "schema": { "type": "number" }, "description": "time inside the renderer (of the first render, for a cached frame)" },
        "X-Encode-Time-Ms": { "schema": { "type": "number" }, "description": "time encoding the frame (of the first render, for a cached frame)" },
        "X-Renderer": { "schema": { "type": "string" }, "description": "GPU adapter name, or cpu" },
        "X-Settings": { "schema": { "type": "string" }, "description": "RenderSettings as compact JSON" },
        "X-Cache": { "schema": { "type": "string", "enum": ["hit", "miss"] }, "description": "hit: answered from the frame cache without rendering" }
    });
    if let (Some(h), Some(v)) = (frame_headers.as_object_mut(), validators.as_object()) {
        h.extend(v.clone());
    }
    let frame_response = json!({
        "description": "the rendered frame in the requested format (sRGB)",
        "headers": frame_headers,
        "content": { "image/png": binary, "image/jpeg": binary, "image/webp": binary }
    });
    let render_errors = json!({
        "200": frame_response,
        "304": { "description": "If-None-Match named this frame's ETag: not rendered, no body", "headers": validators },
        "400": error_response("malformed request"),
        "401": error_response("with --token-for-renders: no bearer token (token_required) or another one (invalid_token)"),
        "403": error_response("host_not_allowed: the Host is not localhost, an IP address or one of --allowed-hosts; cross_site_request: another site's page (Sec-Fetch-Site: cross-site) whose origin is not in --cors-origins"),
        "404": error_response("unknown dataset"),
        "413": error_response("body too large"),
        "422": error_response("invalid field (see error.field); render_too_expensive: the estimated cost (width x height x steps across the volume x bands, 1 in rgba, x (1 + max_reflections) and x 10 for dispersion_tolerance 0 in spectral_refractive) is over --max-render-cost (default 10^12 band-samples), naming the field that drives it most (width, height, step, bands, max_reflections or dispersion_tolerance)"),
        "500": error_response("internal error (code internal or render_failed)"),
        "503": error_response("queue full or overloaded (Retry-After)"),
        "504": error_response("render timed out")
    });
    let hidden = "; control (Cc), format (Cf: bidirectional, zero-width, byte-order mark, soft hyphen) and line or paragraph separator characters are refused (422 invalid_value naming the parameter)";

    let mut doc = json!({
        "openapi": "3.0.3",
        "info": {
            "title": "spectravol",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Spectral volume rendering (RGBA, Kubelka-Munk spectral, refractive) over HTTP. Units: world positions (camera eye, target) are in mm with the volume centred at the origin and extents dims x spacing; orbit distances are in multiples of the volume's largest side; Kubelka-Munk absorption K and scattering S are in 1/mm; transfer-function and material-map values are in the dataset's data units (see value_range); colours are linear sRGB in [0, 1]; transfer-function alpha is the opacity of one sample at step 1 (one smallest voxel spacing), corrected for other steps. Errors are {\"error\": {\"code\", \"message\", \"field\"}}. Every response carries X-Request-Id: the request's own when it is 1-128 characters of A-Za-z0-9._:-, else a generated one; the server's log lines for the request carry it too. Every response also carries X-Served-By, the server's --served-by name (its host name by default), which tells the replica that answered behind a router."
        },
        "paths": {
            "/health": { "get": { "operationId": "health", "description": "Never shed by the concurrency limits or load shedding, so a busy server still answers it.", "responses": {
                "200": { "description": "renderer and store status", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Health" } } } }
            } } },
            "/health/live": { "get": { "operationId": "healthLive", "description": "Liveness: the process answers HTTP. Never shed.", "responses": {
                "200": { "description": "alive", "content": { "application/json": { "schema": { "type": "object", "properties": { "status": { "type": "string", "enum": ["live"] } } } } } }
            } } },
            "/health/ready": { "get": { "operationId": "healthReady", "description": "Readiness: renders can be served. 503 while the render worker has stopped (`worker_stopped`), the GPU renderer is lost and not yet rebuilt (`gpu_unavailable`; the idle worker retries every 5 s) or the store directory (--store-dir) is missing or cannot be written (`store_unavailable`). Never shed.", "responses": {
                "200": { "description": "ready", "content": { "application/json": { "schema": { "type": "object", "properties": { "status": { "type": "string", "enum": ["ready"] } } } } } },
                "503": error_response("not ready: `worker_stopped`, `gpu_unavailable` or `store_unavailable` (Retry-After)")
            } } },
            "/metrics": { "get": { "operationId": "metrics", "description": "Prometheus / OpenMetrics text: `spectravol_http_requests_total` by route pattern, method and status; `spectravol_render_seconds` (histogram) by mode and renderer; `spectravol_render_queue_wait_seconds` (histogram), `spectravol_render_queue_depth` and `_capacity`; `spectravol_datasets`, `spectravol_datasets_resident`, `spectravol_resident_bytes`, `spectravol_pinned_bytes` (uploads without another copy, never evicted), `spectravol_reserved_bytes` (held for uploads in progress), `spectravol_memory_budget_bytes`; `spectravol_renders_cancelled_total` (nobody waited any more), `spectravol_gpu_device_losses_total`; `spectravol_ready`. Never shed.", "responses": {
                "200": { "description": "the metrics", "content": { "application/openmetrics-text": { "schema": { "type": "string" } } } }
            } } },
            "/api/v1/openapi.json": { "get": { "operationId": "openapi", "responses": {
                "200": { "description": "this document", "content": { "application/json": { "schema": { "type": "object" } } } }
            } } },
            "/api/v1/datasets": {
                "get": { "operationId": "listDatasets", "responses": {
                    "200": { "description": "all datasets", "content": { "application/json": { "schema": {
                        "type": "object", "properties": { "datasets": { "type": "array", "items": { "$ref": "#/components/schemas/DatasetSummary" } } } } } } }
                } },
                "post": {
                    "operationId": "uploadDataset",
                    "security": [{}, { "bearer": [] }],
                    "description": "With --store-dir the dataset is written there before the 201 and gets an unguessable id (ds- and 32 hex digits); without it ids are ds-1, ds-2, ... and the dataset lives in memory only, pinned: it is never evicted while listed, and an upload the memory budget cannot hold next to the pinned ones and room for the largest built-in is refused (507 memory_budget_full). With format=raw (the default): raw voxels (x fastest) as the body, exactly dims x dtype size bytes; i16 is stored as u16 offset by 32768 (value range [-32768, 32767]); f32 is scaled to u16 between its min and max (NaN/inf rejected). With format=nrrd (attached header, raw or gzip encoding) or format=nifti (NIfTI-1 .nii or .nii.gz, scl_slope/scl_inter applied): the whole file as the body, at most the upload limit; with format=dicom one DICOM file (a slice or multi-frame; uncompressed transfer syntaxes only, compressed ones are 422 unsupported_file) or an uncompressed tar archive of a series' slice files, sorted by ImagePositionPatient along the slice normal (else InstanceNumber), RescaleSlope/RescaleIntercept applied (units HU for CT); dims, dtype, spacing and endian come from the file headers and must not be given. Data other than unscaled u8/u16/i16 is scaled to u16 between its min and max in data units. NRRD (anatomical space), NIfTI (sform/qform) and DICOM orientation is applied as the nearest axis swaps and flips into RAS+ (+x patient right, +y anterior, +z superior; oblique data approximated, see the dataset's orientation); files without it stay in file order.",
                    "parameters": [
                        query_param("name", json!({ "type": "string", "minLength": 1, "maxLength": 128 }), true, &format!("display name, 1..=128 characters{hidden}")),
                        query_param("format", json!({ "type": "string", "enum": ["raw", "nrrd", "nifti", "dicom"], "default": "raw" }), false, "body format"),
                        query_param("units", json!({ "type": "string", "maxLength": 32 }), false, &format!("units of the data values, e.g. HU{hidden}")),
                        query_param("dims", vec3_csv(), false, "X,Y,Z voxels; required for raw"),
                        query_param("dtype", json!({ "type": "string", "enum": ["u8", "u16", "i16", "f32"] }), false, "required for raw"),
                        query_param("spacing", vec3_csv(), false, "raw only: SX,SY,SZ in mm, default 1,1,1"),
                        query_param("endian", json!({ "type": "string", "enum": ["little", "big"] }), false, "raw only: default little")
                    ],
                    "requestBody": { "required": true, "content": { "application/octet-stream": { "schema": { "type": "string", "format": "binary" } } } },
                    "responses": {
                        "201": { "description": "created", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Dataset" } } } },
                        "400": error_response("raw body length does not match dims x dtype"),
                        "401": error_response("the server has --token: no bearer token (token_required) or another one (invalid_token)"),
                        "403": error_response("host_not_allowed: the Host is not localhost, an IP address or one of --allowed-hosts; cross_site_request: another site's page whose origin is not in --cors-origins"),
                        "415": error_response("Content-Type is not application/octet-stream (unsupported_media_type)"),
                        "413": error_response("larger than the upload limit or memory budget, or file dims over the limits"),
                        "422": error_response("invalid parameter, non-finite voxel, or an invalid or unsupported file (code invalid_file or unsupported_file, field body; the message names the header field, e.g. an NRRD byte skip past the limit)"),
                        "500": error_response("internal error, or store_write_failed: the dataset could not be written to --store-dir (nothing was stored)"),
                        "507": error_response("memory_budget_full: the memory budget (--memory-budget-mib) cannot hold this upload next to the uploads kept in memory (without --store-dir they are never evicted), the uploads in progress (a raw upload reserves its size before its body is read) and room for the largest built-in; too_many_datasets: --max-datasets uploads are held (uploads in progress included)"),
                        "503": error_response("too many uploads at once (--max-upload-concurrency; overloaded, Retry-After)"),
                        "504": error_response("the upload did not finish within the upload timeout; nothing was stored")
                    }
                }
            },
            "/api/v1/datasets/{id}": {
                "parameters": [ { "name": "id", "in": "path", "required": true, "schema": { "type": "string" } } ],
                "get": { "operationId": "getDataset", "responses": {
                    "200": { "description": "the dataset", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Dataset" } } } },
                    "404": error_response("unknown dataset")
                } },
                "delete": { "operationId": "deleteDataset", "security": [{}, { "bearer": [] }], "responses": {
                    "204": { "description": "deleted" },
                    "401": error_response("the server has --token: no bearer token (token_required) or another one (invalid_token)"),
                    "403": error_response("built-in datasets cannot be deleted (builtin_dataset), or host_not_allowed, cross_site_request (as for uploads)"),
                    "404": error_response("unknown dataset")
                } }
            },
            "/api/v1/materials": { "get": { "operationId": "listMaterials", "responses": {
                "200": { "description": "the material library", "content": { "application/json": { "schema": {
                    "type": "object", "properties": { "materials": { "type": "array", "items": { "type": "object", "properties": { "name": { "type": "string" } } } } } } } } }
            } } },
            "/api/v1/presets": { "get": { "operationId": "listPresets",
                "description": "Transfer-function presets (and, for CT, material presets from the library) with the datasets each suits (by data_kind: ct presets suit datasets in Hounsfield units, mri-brain other scans read from medical files, auto any). With ?dataset=ID each preset is resolved for that dataset: its transfer function in the dataset's data units, its library materials where it has them, whether it suits the dataset and whether it is the dataset's default. A render request names one as `preset`.",
                "parameters": [ query_param("dataset", json!({ "type": "string" }), false, "resolve every preset for this dataset") ],
                "responses": {
                    "200": { "description": "the presets", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Presets" } } } },
                    "400": error_response("malformed query"),
                    "404": error_response("unknown dataset"),
                    "422": error_response("unknown query parameter")
                } } },
            "/api/v1/render": {
                "get": { "operationId": "renderGet", "parameters": render_query, "responses": render_errors.clone() },
                "post": {
                    "operationId": "render",
                    "parameters": [if_none_match_param()],
                    "requestBody": { "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/RenderRequest" } } } },
                    "responses": render_errors.clone()
                }
            },
            "/api/v1/datasets/{id}/render": {
                "parameters": [ { "name": "id", "in": "path", "required": true, "schema": { "type": "string" }, "description": "the dataset to render" } ],
                "post": {
                    "operationId": "renderDataset",
                    "description": "POST /api/v1/render with the dataset in the path, so that a router can send every request for a dataset to one replica without reading the body (nginx `hash $dataset_id consistent`). The body may leave `dataset` out; given, it must be the path's id (422 dataset_mismatch naming dataset).",
                    "parameters": [if_none_match_param()],
                    "requestBody": { "required": true, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/DatasetRenderRequest" } } } },
                    "responses": render_errors
                }
            }
        },
        "components": {
          "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer", "description": "--token / SPECTRAVOL_TOKEN / --token-file: required for uploads and deletions when the server has tokens, and for renders with --token-for-renders" } },
          "schemas": {
            "Error": { "type": "object", "required": ["error"], "properties": { "error": {
                "type": "object", "required": ["code", "message", "field"],
                "properties": { "code": { "type": "string" }, "message": { "type": "string" }, "field": { "type": "string", "nullable": true } } } } },
            "RenderMode": { "type": "string", "enum": ["rgba", "spectral", "spectral_refractive"] },
            "Renderer": { "type": "string", "enum": ["auto", "gpu", "cpu"],
                "description": "auto: the GPU on a hardware adapter, else the CPU renderer (also where the only adapter is a software one such as lavapipe, which is slower than the CPU renderer on the same cores); /health's auto_renderer and the X-Renderer header say which" },
            "Gradient": { "type": "string", "enum": ["central", "sobel"] },
            "Vec3": vec3,
            "RenderRequest": {
                "type": "object", "additionalProperties": false, "required": ["dataset", "width", "height"],
                "properties": {
                    "dataset": { "type": "string" },
                    "width": { "type": "integer", "minimum": 1 },
                    "height": { "type": "integer", "minimum": 1 },
                    "camera": { "allOf": [{ "$ref": "#/components/schemas/Camera" }],
                        "description": "the dataset's default view (default_camera) when omitted" },
                    "mode": { "$ref": "#/components/schemas/RenderMode" },
                    "step": { "type": "number", "exclusiveMinimum": true, "minimum": 0, "maximum": 16, "default": 0.5, "description": "units of the smallest voxel spacing" },
                    "bands": { "type": "integer", "minimum": 1, "maximum": 64, "default": 31 },
                    "renderer": { "$ref": "#/components/schemas/Renderer" },
                    "shading": { "type": "boolean", "default": true },
                    "gradient": { "$ref": "#/components/schemas/Gradient" },
                    "precomputed_gradients": { "type": "boolean", "default": false },
                    "transfer_function": { "$ref": "#/components/schemas/TransferFunction" },
                    "preset": { "type": "string", "description": PRESET_DOC },
                    "materials": { "allOf": [{ "$ref": "#/components/schemas/Materials" }], "description": MATERIALS_DOC },
                    "background": { "allOf": [{ "$ref": "#/components/schemas/Background" }],
                        "description": "the dataset's default_background when omitted, else black" },
                    "max_reflections": { "type": "integer", "minimum": 0, "maximum": 32, "default": 5 },
                    "dispersion_tolerance": { "type": "number", "minimum": 0, "maximum": 16, "default": 0.5,
                        "description": DISPERSION_TOLERANCE_DOC },
                    "km_sampling": { "type": "string", "enum": ["preintegrated", "point"], "default": "preintegrated",
                        "description": KM_SAMPLING_DOC },
                    "km_composition": { "type": "string", "enum": ["exact", "paper"], "default": "exact",
                        "description": KM_COMPOSITION_DOC },
                    "filtering": { "type": "string", "enum": ["exact", "hardware"], "default": "exact",
                        "description": FILTERING_DOC },
                    "format": { "allOf": [{ "$ref": "#/components/schemas/OutputFormat" }], "description": FORMAT_DOC },
                    "quality": { "type": "integer", "minimum": 1, "maximum": 100, "default": 85, "description": QUALITY_DOC },
                    "style": { "allOf": [{ "$ref": "#/components/schemas/RenderStyle" }], "description": STYLE_DOC },
                    "isosurfaces": { "type": "array", "minItems": 1, "maxItems": 4,
                        "items": { "$ref": "#/components/schemas/Isosurface" },
                        "description": "surfaces of the isosurface and mixed styles; the dataset's default ones when omitted (a built-in's own, else one where the transfer function turns visible)" },
                    "lighting": { "$ref": "#/components/schemas/Lighting" }
                }
            },
            "RenderStyle": { "type": "string", "enum": ["volume", "isosurface", "mixed"], "default": "volume" },
            "Isosurface": {
                "type": "object", "additionalProperties": false, "required": ["value"],
                "properties": {
                    "value": { "type": "number", "description": "iso value in data units" },
                    "rgb": { "type": "array", "items": { "type": "number", "minimum": 0, "maximum": 1 }, "minItems": 3, "maxItems": 3,
                        "default": [0.9, 0.9, 0.9], "description": "linear sRGB (rgba mode; the spectral modes' reflectance when no material is given)" },
                    "alpha": { "type": "number", "minimum": 0, "maximum": 1, "default": 1, "description": "opacity (1: opaque)" },
                    "material": { "type": "string", "description": "spectral modes: a library material whose infinitely thick layer (R_inf) the surface reflects" }
                }
            },
            "Lighting": {
                "type": "object", "additionalProperties": false,
                "description": LIGHTING_DOC,
                "properties": {
                    "ambient": { "type": "number", "minimum": 0, "maximum": 1, "default": 0.1 },
                    "diffuse": { "type": "number", "minimum": 0, "maximum": 1, "default": 0.7 },
                    "specular": { "type": "number", "minimum": 0, "maximum": 1, "default": 0.2 },
                    "shininess": { "type": "number", "minimum": 0, "maximum": 1000, "default": 10 },
                    "shadows": { "type": "boolean", "default": false,
                        "description": "shadow rays from the isosurfaces toward the light (isosurface and mixed styles; needs shading)" },
                    "shade_at": { "type": "string", "enum": ["segment_midpoint", "sample_points"], "default": "segment_midpoint",
                        "description": SHADE_AT_DOC },
                    "light": { "type": "object", "additionalProperties": false, "properties": {
                        "direction": { "$ref": "#/components/schemas/Vec3", "description": "toward the light; omitted: the headlight (from the eye along every ray)" },
                        "space": { "type": "string", "enum": ["view", "world"], "default": "view",
                            "description": "view: x right, y up, z toward the viewer (turns with the camera); world: the volume's mm axes" },
                        "rgb": { "type": "array", "items": { "type": "number", "minimum": 0, "maximum": 1 }, "minItems": 3, "maxItems": 3,
                            "description": "linear sRGB of the light (default white); in the spectral modes its reflectance spectrum" },
                        "spectrum": { "type": "array", "items": { "type": "number", "minimum": 0, "maximum": 1 },
                            "description": "spectral modes: the light per band relative to D65, one value per band (instead of rgb)" } } }
                }
            },
            "OutputFormat": { "type": "string", "enum": ["png", "jpeg", "webp"], "default": "png" },
            "Camera": { "oneOf": [ { "$ref": "#/components/schemas/OrbitCamera" }, { "$ref": "#/components/schemas/LookAtCamera" } ] },
            "OrbitCamera": {
                "type": "object", "additionalProperties": false, "required": ["azimuth_deg", "elevation_deg", "distance"],
                "properties": {
                    "azimuth_deg": { "type": "number" },
                    "elevation_deg": { "type": "number", "exclusiveMinimum": true, "minimum": -90, "exclusiveMaximum": true, "maximum": 90 },
                    "distance": { "type": "number", "exclusiveMinimum": true, "minimum": 0,
                        "description": "eye distance from the target in multiples of the volume's largest side (2 frames the volume)" },
                    "target": { "$ref": "#/components/schemas/Vec3" },
                    "fov_deg": { "type": "number", "default": 30 },
                    "orthographic": { "type": "boolean", "default": false }
                }
            },
            "LookAtCamera": {
                "type": "object", "additionalProperties": false, "required": ["eye", "target", "up"],
                "properties": {
                    "eye": { "$ref": "#/components/schemas/Vec3" },
                    "target": { "$ref": "#/components/schemas/Vec3" },
                    "up": { "$ref": "#/components/schemas/Vec3" },
                    "fov_deg": { "type": "number", "default": 30 },
                    "orthographic": { "type": "boolean", "default": false }
                }
            },
            "TransferFunction": { "type": "object", "additionalProperties": false, "required": ["points"], "properties": {
                "points": { "type": "array", "minItems": 1, "maxItems": 256, "items": {
                    "type": "object", "additionalProperties": false, "required": ["value", "rgb", "alpha"],
                    "properties": { "value": { "type": "number", "description": "data units" }, "rgb": { "$ref": "#/components/schemas/Vec3" }, "alpha": { "type": "number", "minimum": 0, "maximum": 1 } } } } } },
            "Materials": { "type": "object", "additionalProperties": false, "required": ["points"], "properties": {
                "points": { "type": "array", "minItems": 1, "maxItems": 256, "items": {
                    "type": "object", "additionalProperties": false, "required": ["value"],
                    "properties": { "value": { "type": "number" }, "material": { "allOf": [{ "$ref": "#/components/schemas/Material" }], "nullable": true,
                        "description": "omitted or null: the material derived from the transfer function at this value" } } } } } },
            "Material": { "oneOf": [
                { "type": "string", "description": "library name" },
                { "type": "object", "additionalProperties": false, "required": ["k", "s"], "properties": {
                    "k": { "type": "array", "items": { "type": "number", "minimum": 0 }, "description": "absorption per band, 1/mm" },
                    "s": { "type": "array", "items": { "type": "number", "minimum": 0 }, "description": "scattering per band, 1/mm" },
                    "ior": { "$ref": "#/components/schemas/Ior" } } }
            ] },
            "Ior": { "oneOf": [
                { "type": "number", "minimum": 1, "maximum": 4 },
                { "type": "object", "additionalProperties": false, "required": ["sellmeier"], "properties": { "sellmeier": {
                    "type": "object", "required": ["b", "c"], "properties": { "b": { "$ref": "#/components/schemas/Vec3" }, "c": { "$ref": "#/components/schemas/Vec3", "description": "um^2" } } } } },
                { "type": "object", "additionalProperties": false, "required": ["cauchy"], "properties": { "cauchy": {
                    "type": "object", "required": ["a", "b"], "properties": { "a": { "type": "number" }, "b": { "type": "number" }, "c": { "type": "number" } } } } }
            ] },
            "Background": { "oneOf": [ { "$ref": "#/components/schemas/Vec3" }, { "type": "string", "enum": ["squares", "checker", "white", "black"] } ] },
            "DatasetSummary": { "type": "object", "properties": {
                "id": { "type": "string" }, "name": { "type": "string" },
                "dims": { "type": "array", "items": { "type": "integer" } }, "spacing": { "$ref": "#/components/schemas/Vec3" },
                "dtype": { "type": "string", "enum": ["u8", "u16", "i16", "f32", "i8", "i32", "u32", "f64"], "description": "element type as supplied" },
                "value_range": { "type": "array", "items": { "type": "number" } },
                "units": { "type": "string", "description": "units of the data values, where known" },
                "builtin": { "type": "boolean" }, "resident": { "type": "boolean" } } },
            "Dataset": { "type": "object", "properties": {
                "id": { "type": "string" }, "name": { "type": "string" },
                "dims": { "type": "array", "items": { "type": "integer" } }, "spacing": { "$ref": "#/components/schemas/Vec3" },
                "dtype": { "type": "string", "enum": ["u8", "u16", "i16", "f32", "i8", "i32", "u32", "f64"], "description": "element type as supplied" },
                "units": { "type": "string", "description": "units of the data values, where known" },
                "storage": { "type": "string", "enum": ["u8", "u16"] },
                "value_range": { "type": "array", "items": { "type": "number" }, "description": "data units of stored 0 and stored max" },
                "data_range": { "type": "array", "items": { "type": "number" }, "description": "min and max present, data units" },
                "histogram": { "type": "array", "items": { "type": "integer" }, "description": "256 bins over value_range" },
                "data_histogram": { "type": "array", "items": { "type": "integer" }, "description": "256 bins over data_range (the values present)" },
                "data_kind": { "type": "string", "enum": ["ct", "mri", "other"], "description": "ct: units HU, or no units and values from air (-1000 HU, padding to -3100) up, read from a medical file; mri: another scan read from NRRD, NIfTI or DICOM; other: raw data and built-ins" },
                "default_preset": { "type": "string", "description": "datasets that came without a transfer function: the preset their default_transfer_function was made from (ct-skin for CT, mri-brain for MRI, else auto: the histogram's dominant background value clear)" },
                "builtin": { "type": "boolean" }, "voxel_bytes": { "type": "integer" }, "resident": { "type": "boolean" },
                "default_transfer_function": { "$ref": "#/components/schemas/TransferFunction" },
                "default_materials": { "$ref": "#/components/schemas/Materials" },
                "default_background": { "$ref": "#/components/schemas/Background" },
                "default_camera": { "$ref": "#/components/schemas/Camera" },
                "default_isosurfaces": { "type": "array", "items": { "$ref": "#/components/schemas/Isosurface" },
                    "description": "what the isosurface and mixed styles show when a request gives no isosurfaces: a built-in's own; for other datasets one opaque surface where the transfer function first turns visible, in its colour there (this list is the dataset's default transfer function's; a request with its own transfer_function gets that one's), else at the middle of data_range" },
                "orientation": { "type": "string", "description": "datasets read from volume files: `RAS` (x, y, z run towards patient right, anterior, superior), `RAS (oblique, up to N° approximated)` or `file order` (no usable orientation in the file)" } } },
            "Health": { "type": "object", "properties": {
                "status": { "type": "string", "enum": ["ok", "degraded"], "description": "degraded: renders cannot be served now; `problems` says why (as /health/ready's 503)" },
                "problems": { "type": "array", "items": { "type": "string", "enum": ["worker_stopped", "gpu_unavailable", "store_unavailable"] } },
                "adapter": { "type": "string" }, "backend": { "type": "string" },
                "adapter_kind": { "type": "string", "enum": ["hardware", "software", "cpu", "none"],
                    "description": "software: a software GPU adapter (lavapipe) that runs on the CPU's cores" },
                "warnings": { "type": "array", "items": { "type": "string" },
                    "description": "what an operator should know, e.g. a lavapipe older than Mesa 25, which leaks memory on every frame" },
                "cpu_fallback": { "type": "boolean" }, "gpu_available": { "type": "boolean" },
                "auto_renderer": { "type": "string", "enum": ["gpu", "cpu", "none"],
                    "description": "what `renderer: auto` serves from: the GPU on a hardware adapter, the CPU renderer where the only adapter is a software one (it is faster there) or there is none" },
                "datasets_resident": { "type": "integer" },
                "datasets": { "type": "object", "properties": { "datasets": { "type": "integer" }, "resident": { "type": "integer" }, "resident_bytes": { "type": "integer" }, "pinned_bytes": { "type": "integer" }, "reserved_bytes": { "type": "integer" }, "used_bytes": { "type": "integer" }, "budget_bytes": { "type": "integer" }, "uploads": { "type": "integer" }, "max_uploads": { "type": "integer", "description": "--max-datasets" } } },
                "memory": { "type": "object", "description": "the host memory budget (--memory-budget-mib) of resident voxels: used_bytes is resident voxels (pinned uploads included) plus reservations of uploads in progress", "properties": { "budget_bytes": { "type": "integer" }, "used_bytes": { "type": "integer" }, "used_fraction": { "type": "number" }, "pinned_bytes": { "type": "integer", "description": "uploads kept in memory only (no --store-dir), never evicted" }, "reserved_bytes": { "type": "integer", "description": "held for uploads in progress" } } },
                "gpu_memory_used_bytes": { "type": "integer", "nullable": true },
                "frame_cache": { "type": "object", "description": "encoded frames kept for identical requests (--frame-cache-bytes)", "properties": {
                    "entries": { "type": "integer" }, "bytes": { "type": "integer" }, "budget_bytes": { "type": "integer" },
                    "hits": { "type": "integer" }, "misses": { "type": "integer" } } },
                "queue": { "type": "object", "properties": { "depth": { "type": "integer" }, "pending": { "type": "integer" } } },
                "uptime_s": { "type": "integer" } } },
            "Presets": { "type": "object", "properties": {
                "dataset": { "type": "string", "description": "with ?dataset: the dataset they are resolved for" },
                "data_kind": { "type": "string", "enum": ["ct", "mri", "other"] },
                "presets": { "type": "array", "items": { "type": "object", "properties": {
                    "name": { "type": "string", "enum": ["auto", "ct-skin", "ct-bone", "ct-vessels", "mri-brain"] },
                    "description": { "type": "string" },
                    "kind": { "type": "string", "enum": ["any", "ct", "mri"], "description": "the data_kind it is made for" },
                    "library_materials": { "type": "boolean", "description": "the spectral modes use its library material map; else materials are derived from its transfer function" },
                    "datasets": { "type": "array", "items": { "type": "string" }, "description": "ids of the datasets it suits" },
                    "suits": { "type": "boolean", "description": "with ?dataset" },
                    "default": { "type": "boolean", "description": "with ?dataset: the dataset's default transfer function is this preset" },
                    "transfer_function": { "$ref": "#/components/schemas/TransferFunction" },
                    "materials": { "$ref": "#/components/schemas/Materials" } } } } } },
            "RenderSettings": { "type": "object", "properties": {
                "mode": { "$ref": "#/components/schemas/RenderMode" }, "bands": { "type": "integer" }, "step": { "type": "number" },
                "renderer": { "type": "string", "enum": ["gpu", "cpu"] }, "width": { "type": "integer" }, "height": { "type": "integer" },
                "dispersion_tolerance": { "type": "number", "description": "only in the spectral_refractive mode" },
                "km_sampling": { "type": "string", "enum": ["preintegrated", "point"], "description": "spectral modes (point in spectral_refractive where a material bends light)" },
                "km_composition": { "type": "string", "enum": ["exact", "paper"], "description": "spectral modes" },
                "format": { "$ref": "#/components/schemas/OutputFormat" },
                "quality": { "type": "integer", "description": "jpeg only: the quality used" },
                "materials": { "type": "string", "enum": ["request", "preset", "dataset", "transfer_function"],
                    "description": "spectral modes: where the materials came from (transfer_function: derived from the transfer function in use)" },
                "style": { "$ref": "#/components/schemas/RenderStyle" },
                "isosurfaces": { "type": "integer", "description": "surface styles: how many isosurfaces were drawn" } } }
        } }
    });
    // The body of POST /api/v1/datasets/{id}/render: RenderRequest with `dataset` optional (the path names it).
    let mut dataset_render = doc["components"]["schemas"]["RenderRequest"].clone();
    dataset_render["required"] = json!(["width", "height"]);
    dataset_render["properties"]["dataset"] =
        json!({ "type": "string", "description": "optional; when given, the path's id" });
    doc["components"]["schemas"]["DatasetRenderRequest"] = dataset_render;
    doc
}

fn if_none_match_param() -> Value {
    json!({ "name": "If-None-Match", "in": "header", "required": false, "schema": { "type": "string" },
        "description": "an ETag of an earlier frame (or a list, or *): 304 Not Modified without rendering when it names this request's frame" })
}

/// What `format` does, for both forms of the render request.
const FORMAT_DOC: &str = "encoding of the frame: `png` (lossless, with an sRGB chunk), `jpeg` (lossy, at `quality`;     sides up to 65535) or `webp` (lossless VP8L; sides up to 16384)";

/// What `quality` does.
const QUALITY_DOC: &str =
    "jpeg only, 1..=100 (default 85); given with png or webp (both lossless) it is a 422     naming `quality`";

const ETAG_DOC: &str = "strong tag of this frame: a hash of the resolved render job (dataset defaults applied), the     dataset's content and the encoding; it changes when the dataset's content does (a deleted and re-uploaded     dataset gets a new id; a regenerated one new content) and on a server restart";

const CACHE_CONTROL_DOC: &str = "`public, max-age=86400` for built-in datasets (content fixed by the id; a day, since an upgrade may render them differently); `no-cache` for uploads and data-directory files (revalidate with If-None-Match)";

/// What `dispersion_tolerance` does, for both forms of the render request.
const DISPERSION_TOLERANCE_DOC: &str = "spectral_refractive mode, voxels: once the bands disperse, each follows its \
    own path, but neighbouring bands share the volume samples of their middle band while their own sample points \
    lie within this distance of it; 0 samples every band on its own path (exact, slowest)";

/// What `preset` does.
const PRESET_DOC: &str = "a preset name from GET /api/v1/presets (auto, ct-skin, ct-bone, ct-vessels, mri-brain) \
    instead of `transfer_function` (both given: 422 naming `preset`; an unknown name: 422 unknown_preset naming \
    `preset`); it is resolved for the dataset (auto and mri-brain from its histogram). In the spectral modes the CT \
    presets bring library materials (air, soft-tissue, bone, haemoglobin) unless `materials` is given; the others \
    derive materials from their transfer function";

/// Where the spectral modes' materials come from, and how they are derived from a transfer function.
const MATERIALS_DOC: &str = "spectral modes: the material map. When omitted, materials are derived from the \
    transfer function: from the request's `transfer_function` when it gives one, else the dataset's \
    default_materials are used where it has them, else they are derived from the dataset's transfer function \
    (X-Settings' `materials` says which). Derived materials: each colour point becomes a bounded reflectance \
    spectrum (Jakob-Hanika fit, clamped to [1e-4, 1 - 1e-4]) taken as the infinitely thick layer's reflectance \
    R_inf, so K/S = (1 - R_inf)^2 / (2 R_inf); K and S are scaled so that a layer one unit step thick (the \
    smallest voxel spacing) hides 1 - alpha of what lies behind it, as in the RGBA mode: its transmittance T has \
    T^2 = 1 - alpha (light crosses it in and back out; alpha capped at 1 - 1e-6). Alpha 0 is clear; segments with \
    some opacity are sampled at 4 points so that the material map follows the transfer function's colour and \
    alpha between its points; the index of refraction is 1 (no refraction). Opaque regions match the RGBA image's \
    colours; translucent ones come out somewhat darker (a scattering layer reflects less than RGBA's emission). \
    A point without a material (omitted or null) takes the derived ones: a run of such points becomes the derived \
    map over its values, blending into the given materials on either side as between any two points (what the web \
    client's editor sends for points with no material picked)";

/// What `km_sampling` does.
const KM_SAMPLING_DOC: &str = "spectral mode: `preintegrated` makes each step a layer integrated over the material \
    map between the values at its two ends (thin shells of material are not missed: no rings or speckle), `point` \
    one homogeneous layer with the material at its midpoint (the paper's; faster). spectral_refractive samples \
    points where a material bends light; where none does (every index 1, as the air outside) it renders as the \
    spectral mode, with this sampling";

/// What `style` does.
const STYLE_DOC: &str = "volume: direct volume rendering (default); isosurface: the isosurfaces alone, each crossing refined by bisection so the surface does not move with the step; mixed: the volume up to each isosurface, then the surface. Every mode renders every style; in spectral_refractive the surfaces are found along the refracted paths (a surface is a layer, not an interface; lit by the headlight along its leg; shadow rays go straight toward that light; dispersed bands each find their own crossings), and where no material bends light (every index 1) the scene is the spectral mode's.";

/// What `lighting` does.
const LIGHTING_DOC: &str = "with shading: f = ambient + diffuse |n.l| scales what a sample reflects and specular |n.h|^shininess adds a highlight (VTK's defaults: 0.1, 0.7, 0.2, 10), two-sided, from one directional light; in the spectral modes the result is capped at 1 - T so R + T <= 1. The spectral_refractive mode lights each path leg by a headlight along it.";

/// What `lighting.shade_at` does.
const SHADE_AT_DOC: &str = "where volume segments read the gradient they are lit with: segment_midpoint (default, the reference) or sample_points, where the value is sampled (a pre-integrated segment's back end, as VTK's ray casters shade their samples; a point-sampled spectral segment's midpoint): the CPU reads that gradient from the value's own texels, one fetch per segment instead of two, and the light moves by up to half a step (its error is in docs/benchmarks.md). Not in spectral_refractive (422).";

/// What `filtering` does.
const FILTERING_DOC: &str =
    "GPU renderer: scalar samples and stored gradients (precomputed or packed) trilinearly filtered \
by hand from eight texel loads with f32 weights (`exact`, what the CPU reference does) or by the GPU's linear sampler \
(`hardware`: one fetch each, with the hardware's sub-texel weight precision, the gradients kept as f16 for it, and in \
RGBA the pre-integration table looked up through the sampler too where the adapter filters 32-bit floats; within \
the project's image tolerance of `exact`, errors in docs/peer.md and docs/benchmarks.md). The CPU renderer and scenes \
that refract always filter exactly.";

/// What `km_composition` does.
const KM_COMPOSITION_DOC: &str = "spectral modes: `exact` composes layers with the stack's reflectance seen from \
    behind where light reflected by a deeper layer meets it (exact for any stack); `paper` uses the paper's eq. (1) \
    as printed, exact only for stacks of identical layers, to reproduce the paper's images";

/// `GET /api/v1/openapi.json`.
pub async fn openapi_doc() -> Json<Value> {
    Json(document())
}
