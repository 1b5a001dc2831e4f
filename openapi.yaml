openapi: 3.0.3
info:
  title: motiondb
  version: 0.1.0
  description: |
    A motion-capture database that finds BVH clips by what they look like.
    Every error answers `{"error": {"code", "message", ...}}` (schema `Error`).

    Keys are optional. With `MOTIONDB_API_KEY` set, writes (uploads,
    deletes, settings, rebuilds) need `Authorization: Bearer <key>`; with
    `MOTIONDB_READ_KEY` set too, reads (every GET, and searches) need either
    key. `/healthz` never needs one. Without keys every request is allowed.
  license:
    name: MIT OR Apache-2.0
servers:
  - url: http://127.0.0.1:8080
security:
  - {}
  - bearer: []
paths:
  /:
    get:
      summary: The web page (upload, browse, play, search, pose space)
      description: |
        Static files embedded in the binary. The page is a client of this API
        like any other; `Cache-Control: no-cache` with an ETag.
      operationId: webPage
      responses:
        "200":
          description: The page
          content:
            text/html:
              schema: {type: string}
        "304": {description: Not modified (If-None-Match)}
  /assets/{file}:
    parameters:
      - {name: file, in: path, required: true, schema: {type: string}, description: "A file of the page: style.css, api.js, player.js, plot.js, app.js, favicon.svg"}
      - {name: v, in: query, schema: {type: string}, description: The file's version as the page links it; with the current one the answer may be cached for a year}
    get:
      summary: A file of the web page
      operationId: webAsset
      responses:
        "200":
          description: The file, with its content type
          content:
            text/javascript:
              schema: {type: string}
            text/css:
              schema: {type: string}
            image/svg+xml:
              schema: {type: string}
        "304": {description: Not modified (If-None-Match)}
        "404": {$ref: "#/components/responses/NotFound"}
  /positions:
    parameters:
      - $ref: "#/components/parameters/Fps"
    post:
      summary: Joint positions of a clip in the body, for playback (not stored)
      description: The same answer as a stored clip's `positions`, for a query file the browser has not stored.
      operationId: bodyPositions
      requestBody:
        required: true
        description: A BVH file. Its grammar is more than a schema can say, so bytes that fit the schema but are not a BVH file answer 400 `invalid_bvh` (with line, column and `reason`).
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          multipart/form-data:
            schema:
              type: object
              properties:
                file: {type: string, format: binary}
      responses:
        "200":
          description: The clip posed for playback
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Positions"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "413": {$ref: "#/components/responses/TooLarge"}
        "415": {$ref: "#/components/responses/UnsupportedMediaType"}
  /healthz:
    get:
      summary: Liveness check
      operationId: healthz
      security: []
      responses:
        "200":
          description: The service is up
          content:
            application/json:
              schema:
                type: object
                properties:
                  status: {type: string, example: ok}
                  version: {type: string}
  /metrics:
    get:
      summary: Prometheus metrics (text exposition format 0.0.4)
      description: |
        Requests by route template, method and status; latency histograms by
        route; clips and frames per collection; the generation and state of
        each collection's index; index builds by outcome and their durations.
        Needs the read key when one is set.
      operationId: metrics
      responses:
        "200":
          description: The exposition
          content:
            text/plain:
              schema: {type: string}
        "401": {$ref: "#/components/responses/Unauthorized"}
  /collections:
    get:
      summary: List collections
      operationId: listCollections
      responses:
        "200":
          description: All collections, by name
          content:
            application/json:
              schema:
                type: object
                properties:
                  collections:
                    type: array
                    items: {$ref: "#/components/schemas/Collection"}
        "401": {$ref: "#/components/responses/Unauthorized"}
  /collections/{collection}:
    parameters:
      - $ref: "#/components/parameters/Collection"
    get:
      summary: Show a collection (skeleton, clip count, settings)
      operationId: getCollection
      responses:
        "200":
          description: The collection
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Collection"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
    put:
      summary: Create a collection, or replace its settings
      operationId: putCollection
      requestBody:
        required: false
        description: Index settings as a JSON object; an empty body keeps the current (or default) settings.
        content:
          application/json:
            schema: {$ref: "#/components/schemas/Settings"}
      responses:
        "200":
          description: The collection existed; its settings were replaced
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Collection"}
        "201":
          description: The collection was created
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Collection"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "408": {$ref: "#/components/responses/Timeout"}
        "409":
          description: "`mixed_rigs`: the settings are single-rig (skeleton-bound features, the paper preset) and the collection holds clips of several skeletons; nothing changed"
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Error"}
    delete:
      summary: Delete a collection and all of its clips
      operationId: deleteCollection
      responses:
        "204": {description: Deleted}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {$ref: "#/components/responses/NotFound"}
  /collections/{collection}/clips:
    parameters:
      - $ref: "#/components/parameters/Collection"
    get:
      summary: List a collection's clips in upload order
      operationId: listClips
      parameters:
        - {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 1000, default: 50}}
        - {name: offset, in: query, schema: {type: integer, minimum: 0, maximum: 18446744073709551615, default: 0}, description: Clips to skip (at most 2^64 - 1)}
        - {name: name, in: query, schema: {type: string}, description: "Only clips whose name contains this, case ignored; `total` counts the matches"}
      responses:
        "200":
          description: One page of clips
          content:
            application/json:
              schema:
                type: object
                required: [clips, total, limit, offset]
                properties:
                  clips:
                    type: array
                    items: {$ref: "#/components/schemas/Clip"}
                  total: {type: integer}
                  limit: {type: integer}
                  offset: {type: integer}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
    post:
      summary: Upload one clip (raw body) or several (multipart/form-data)
      description: |
        A raw body (`application/octet-stream`, `text/plain` or curl's default
        `application/x-www-form-urlencoded`) is one BVH file named by `name`.
        A `multipart/form-data` body holds one or more file fields, each named
        by its file name (or by `name` when there is exactly one). The first
        upload creates the collection. Either every file of a request is
        stored, or none is.
      operationId: uploadClips
      parameters:
        - {name: name, in: query, schema: {type: string, maxLength: 255}, description: The clip's name}
      requestBody:
        required: true
        description: "One BVH file, or several as multipart file fields. A BVH file's grammar is more than a schema can say, so bytes that fit the schema but are not a BVH file answer 400 `invalid_bvh` (with line, column and `reason`), and a clip whose skeleton does not map onto the canonical body 422 (with skeleton-bound settings, the paper preset: a clip whose skeleton differs from the collection's)."
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          multipart/form-data:
            schema:
              type: object
              properties:
                file:
                  type: array
                  items: {type: string, format: binary}
      responses:
        "200":
          description: Every file was already stored (same bytes); nothing was written
          content:
            application/json:
              schema:
                oneOf:
                  - $ref: "#/components/schemas/UploadedClip"
                  - $ref: "#/components/schemas/UploadedClips"
        "201":
          description: 'Stored. A raw upload answers the clip; a multipart upload answers `{"clips": [...]}`'
          headers:
            Location:
              schema: {type: string}
              description: The new clip's URL (raw uploads)
          content:
            application/json:
              schema:
                oneOf:
                  - $ref: "#/components/schemas/UploadedClip"
                  - $ref: "#/components/schemas/UploadedClips"
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "408": {$ref: "#/components/responses/Timeout"}
        "413": {$ref: "#/components/responses/TooLarge"}
        "415": {$ref: "#/components/responses/UnsupportedMediaType"}
        "422": {$ref: "#/components/responses/SkeletonMismatch"}
  /collections/{collection}/clips/{id}:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - $ref: "#/components/parameters/ClipId"
    get:
      summary: A clip's metadata and rig
      operationId: getClip
      responses:
        "200":
          description: The clip, and how its skeleton maps onto the canonical body
          content:
            application/json:
              schema: {$ref: "#/components/schemas/ClipDetails"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
    delete:
      summary: Delete a clip
      operationId: deleteClip
      responses:
        "204": {description: Deleted}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {$ref: "#/components/responses/NotFound"}
  /collections/{collection}/clips/{id}/bvh:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - $ref: "#/components/parameters/ClipId"
    get:
      summary: The clip's original bytes, unchanged
      operationId: getClipBvh
      responses:
        "200":
          description: The uploaded file
          content:
            application/octet-stream:
              schema: {type: string, format: binary}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
  /collections/{collection}/clips/{id}/positions:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - $ref: "#/components/parameters/ClipId"
      - $ref: "#/components/parameters/Fps"
    get:
      summary: Every joint's world position per frame (forward kinematics), for playback
      operationId: clipPositions
      responses:
        "200":
          description: The clip posed for playback
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Positions"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "404": {$ref: "#/components/responses/NotFound"}
  /collections/{collection}/clips/{id}/similar:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - $ref: "#/components/parameters/ClipId"
      - $ref: "#/components/parameters/Limit"
      - $ref: "#/components/parameters/Offset"
      - $ref: "#/components/parameters/Members"
      - $ref: "#/components/parameters/MinScore"
      - $ref: "#/components/parameters/Path"
    get:
      summary: Motion sets and clips similar to a stored clip (the clip itself is left out)
      operationId: similarClips
      responses:
        "200":
          description: Ranked sets and the flat clip ranking
          content:
            application/json:
              schema: {$ref: "#/components/schemas/SearchAnswer"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
        "409": {$ref: "#/components/responses/NotReady"}
  /collections/{collection}/clips/{id}/segments/similar:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - $ref: "#/components/parameters/ClipId"
      - {name: start, in: query, schema: {type: integer, minimum: 0, default: 0}, description: First frame of the query range}
      - {name: end, in: query, schema: {type: integer, minimum: 1}, description: "Frame after the query range's last (end exclusive; default: the clip's frame count)"}
      - {name: exclude_self, in: query, schema: {type: boolean, default: false}, description: "Leave out hits overlapping the query range by more than half (by default the range itself is the first hit)"}
      - $ref: "#/components/parameters/SegmentLimit"
    get:
      summary: Ranges of stored clips similar to a range of a stored clip (the range itself first, unless `exclude_self`)
      operationId: similarSegments
      responses:
        "200":
          description: Ranked ranges of stored clips
          content:
            application/json:
              schema: {$ref: "#/components/schemas/SegmentAnswer"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
        "409": {$ref: "#/components/responses/NotReady"}
  /collections/{collection}/search:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - $ref: "#/components/parameters/Limit"
      - $ref: "#/components/parameters/Offset"
      - $ref: "#/components/parameters/Members"
      - $ref: "#/components/parameters/MinScore"
      - $ref: "#/components/parameters/Path"
    post:
      summary: Motion sets and clips similar to an uploaded clip (not stored)
      operationId: search
      requestBody:
        required: true
        description: A BVH file (the query). Its grammar is more than a schema can say, so bytes that fit the schema but are not a BVH file answer 400 `invalid_bvh` (with line, column and `reason`).
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          multipart/form-data:
            schema:
              type: object
              properties:
                file: {type: string, format: binary}
      responses:
        "200":
          description: Ranked sets and the flat clip ranking
          content:
            application/json:
              schema: {$ref: "#/components/schemas/SearchAnswer"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
        "408": {$ref: "#/components/responses/Timeout"}
        "409": {$ref: "#/components/responses/NotReady"}
        "413": {$ref: "#/components/responses/TooLarge"}
        "415": {$ref: "#/components/responses/UnsupportedMediaType"}
        "422": {$ref: "#/components/responses/SkeletonMismatch"}
  /collections/{collection}/search/segments:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - $ref: "#/components/parameters/SegmentLimit"
    post:
      summary: Ranges of stored clips (long takes included) similar to an uploaded clip (not stored)
      operationId: searchSegments
      requestBody:
        required: true
        description: A BVH file (the query), as for `search`.
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          multipart/form-data:
            schema:
              type: object
              properties:
                file: {type: string, format: binary}
      responses:
        "200":
          description: Ranked ranges of stored clips
          content:
            application/json:
              schema: {$ref: "#/components/schemas/SegmentAnswer"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
        "408": {$ref: "#/components/responses/Timeout"}
        "409": {$ref: "#/components/responses/NotReady"}
        "413": {$ref: "#/components/responses/TooLarge"}
        "415": {$ref: "#/components/responses/UnsupportedMediaType"}
        "422": {$ref: "#/components/responses/SkeletonMismatch"}
  /collections/{collection}/index:
    parameters:
      - $ref: "#/components/parameters/Collection"
    get:
      summary: The collection's index state
      operationId: indexStatus
      responses:
        "200":
          description: State of the served index and of any build
          content:
            application/json:
              schema: {$ref: "#/components/schemas/IndexStatus"}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
  /collections/{collection}/index/rebuild:
    parameters:
      - $ref: "#/components/parameters/Collection"
    post:
      summary: Queue a full rebuild of the collection's index (never an incremental step)
      operationId: rebuildIndex
      responses:
        "202":
          description: Queued
          content:
            application/json:
              schema:
                type: object
                properties:
                  state: {type: string, enum: [empty, queued, building, ready, failed]}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "403": {$ref: "#/components/responses/Forbidden"}
        "404": {$ref: "#/components/responses/NotFound"}
  /collections/{collection}/index/embedding:
    parameters:
      - $ref: "#/components/parameters/Collection"
      - {name: sample, in: query, schema: {type: integer, minimum: 1, maximum: 20000, default: 2000}, description: At most this many landmark points}
    get:
      summary: Landmark points of the pose space, for plotting
      operationId: indexEmbedding
      responses:
        "200":
          description: Points with their first two coordinates, all coordinates, pose cluster and clip
          content:
            application/json:
              schema:
                type: object
                properties:
                  generation: {type: integer}
                  dims: {type: integer}
                  points:
                    type: array
                    items:
                      type: object
                      properties:
                        x: {type: number}
                        y: {type: number}
                        coords: {type: array, items: {type: number}}
                        cluster: {type: integer}
                        clip: {type: string}
        "400": {$ref: "#/components/responses/BadRequest"}
        "401": {$ref: "#/components/responses/Unauthorized"}
        "404": {$ref: "#/components/responses/NotFound"}
        "409": {$ref: "#/components/responses/NotReady"}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: The write key (`MOTIONDB_API_KEY`) or, for reads, the read key (`MOTIONDB_READ_KEY`)
  parameters:
    Limit: {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 100, default: 10}, description: Motion sets to answer}
    SegmentLimit: {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 100, default: 10}, description: Ranges to answer}
    Offset: {name: offset, in: query, schema: {type: integer, minimum: 0, maximum: 18446744073709551615, default: 0}, description: Sets to skip (at most 2^64 - 1)}
    Members: {name: members, in: query, schema: {type: integer, minimum: 1, maximum: 100, default: 10}, description: Clips shown per set}
    MinScore: {name: min_score, in: query, schema: {type: number}, description: Leave out sets scoring below this log-likelihood per frame}
    Path: {name: path, in: query, schema: {type: boolean, default: false}, description: "Also answer `query.path`: the query's embedded frames, for drawing its path through the pose space"}
    Fps:
      name: fps
      in: query
      schema: {type: integer, minimum: 1, maximum: 240, default: 30}
      description: |
        At most this many frames per second: every n-th frame of the clip is
        shown (the first included), for the smallest n that meets the bound,
        so no pose is interpolated. A clip recorded at or below the rate keeps
        every frame.
    Collection:
      name: collection
      in: path
      required: true
      description: 1-64 ASCII letters, digits, `-`, `_` or `.`, starting with a letter or digit
      schema: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"}
    ClipId:
      name: id
      in: path
      required: true
      schema: {type: string, pattern: "^[0-9a-f]{16}$"}
  responses:
    Unauthorized:
      description: A key is needed and is missing, malformed (`reason` `missing_key`, `malformed_authorization`) or wrong (`invalid_key`)
      headers:
        WWW-Authenticate:
          schema: {type: string, example: 'Bearer realm="motiondb"'}
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    Forbidden:
      description: The read-only key was sent for a write (`reason` `read_only_key`)
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    NotReady:
      description: The collection has no ready index yet; the message names its state
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    BadRequest:
      description: Malformed request or BVH file; `line`, `column`, `joint`, `file`, `field` say where
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    NotFound:
      description: No such collection, clip or route
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    Timeout:
      description: The body stopped arriving for longer than the body idle timeout (`code` `timeout`)
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    TooLarge:
      description: The body is larger than the server's limit
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    UnsupportedMediaType:
      description: The body's content type is not a BVH upload
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    SkeletonMismatch:
      description: >-
        The clip's skeleton does not fit the collection: `skeleton_unmapped` when it does not map
        onto the canonical body (the message names the canonical joints not found), or
        `skeleton_mismatch` when the collection's features are skeleton-bound (the paper preset,
        which holds clips of one skeleton) and it differs from the collection's (`joint` names the
        first joint that differs)
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
  schemas:
    Settings:
      type: object
      additionalProperties: false
      description: |
        Index settings: overrides of a preset, object by object (a field left
        out keeps the preset's value). Unknown keys answer 400 at any depth.
        Besides the bounds below the server checks combinations (400 naming
        the field): a feature weight only when its block is on (a weight of a
        block that is off is not read); `embedding.landmarks` at least
        `embedding.dims + 2`;
        `pca` needs `features.encoding` `sin_cos`; `clusters.sample_size` at
        least `40 + 2 * clusters.k`; `features` need angles, positions or (canonical) bones;
        `rerank.dims` and `embedding.dims` at most the feature dimensions of
        the clips (at build time).
      properties:
        preset: {type: string, enum: [default, paper]}
        features: {$ref: "#/components/schemas/FeatureSettings"}
        embedding:
          type: object
          additionalProperties: false
          properties:
            method: {type: string, enum: [laplacian, pca, mds]}
            dims: {type: integer, minimum: 1, maximum: 256}
            landmarks: {type: integer, minimum: 3, maximum: 50000}
            knn: {type: integer, minimum: 1, maximum: 1000}
            kernel:
              description: "The kernel width `c` of `exp(-d / (2c))`: fixed, or the median k-NN distance times a scale; either variant may replace the preset's"
              oneOf:
                - type: object
                  additionalProperties: false
                  required: [fixed]
                  properties:
                    fixed: {type: number, exclusiveMinimum: true, minimum: 0}
                - type: object
                  additionalProperties: false
                  required: [median_knn]
                  properties:
                    median_knn: {type: number, exclusiveMinimum: true, minimum: 0}
            nystrom_k: {type: integer, minimum: 1, maximum: 1000}
            hz: {type: number, nullable: true, exclusiveMinimum: true, minimum: 0, description: "Frames per second the pose pipeline sees; null: every frame"}
        clusters:
          type: object
          additionalProperties: false
          properties:
            k: {type: integer, minimum: 1, maximum: 18446744073709551615}
            samples: {type: integer, minimum: 1, maximum: 18446744073709551615}
            sample_size: {type: integer, nullable: true, minimum: 42, maximum: 18446744073709551615}
            dims: {type: integer, nullable: true, minimum: 1, maximum: 18446744073709551615, description: "Cluster poses on the leading `dims` coordinates of the embedding (at most all); null: on all"}
        strings:
          type: object
          additionalProperties: false
          properties:
            min_run: {type: integer, minimum: 1, maximum: 18446744073709551615}
        sets:
          type: object
          additionalProperties: false
          properties:
            max_size: {type: integer, minimum: 1, maximum: 18446744073709551615}
            quantile: {type: number, exclusiveMinimum: true, minimum: 0, maximum: 1}
            merge_jaccard: {type: number, nullable: true, exclusiveMinimum: true, minimum: 0, maximum: 1}
        hmm:
          type: object
          additionalProperties: false
          properties:
            states: {type: integer, minimum: 1, maximum: 999, description: "At most 999: the HMMs' transition and initial floors (0.001) must stay below 1 / states"}
            max_iters: {type: integer, minimum: 0, maximum: 18446744073709551615}
            hz: {type: number, nullable: true, exclusiveMinimum: true, minimum: 0, description: "Frames per second the HMMs see; null: every frame"}
        rerank:
          type: object
          nullable: true
          additionalProperties: false
          description: "The DTW re-ranking stage; null: the sets in HMM order (the paper)"
          properties:
            candidates: {type: integer, minimum: 1, maximum: 18446744073709551615}
            features: {$ref: "#/components/schemas/FeatureSettings"}
            dims: {type: integer, minimum: 1, maximum: 256}
            hz: {type: number, exclusiveMinimum: true, minimum: 0}
            distance:
              type: object
              additionalProperties: false
              properties:
                band: {type: number, minimum: 0, maximum: 1}
                step_penalty: {type: number, minimum: 0}
                charge_length: {type: boolean}
                tempo_weight: {type: number, minimum: 0}
            mixed:
              type: object
              nullable: true
              additionalProperties: false
              description: >-
                In a collection whose clips have more than one skeleton (joint names, tree,
                channels), the re-ranking features without the room origin: the canonical
                body's origin point replaced by the pelvis `trajectory` seconds before and
                after each frame. Default `{"trajectory": 3}`; null keeps the features as set
                whatever the skeletons
              properties:
                trajectory: {type: number, exclusiveMinimum: true, minimum: 0}
        candidates:
          type: object
          additionalProperties: false
          description: >-
            The candidate stage of a large collection: a query scores the sets holding the
            `clips` clips that share most motion words with it and the `nearest` clips nearest
            by a summary of its ranking sequence, and the `sets` sets whose medoids' summaries
            are nearest; a collection of at most `clips + nearest` clips is scanned whole. A
            build forms the motion sets from each clip's exact distance to the `neighbours`
            clips sharing most motion words with it (at least `sets.max_size`)
          properties:
            clips: {type: integer, minimum: 0, maximum: 18446744073709551615}
            nearest: {type: integer, minimum: 0, maximum: 18446744073709551615}
            sets: {type: integer, minimum: 0, maximum: 18446744073709551615}
            neighbours: {type: integer, minimum: 1, maximum: 18446744073709551615}
        seed: {type: integer, minimum: 0, maximum: 18446744073709551615}
        rig:
          type: object
          description: "Joint overrides for mapping the collection's skeletons onto the canonical body, for rigs that neither the name tables nor the structure map: canonical joint -> the skeleton's joint name, e.g. {\"left_hip\": \"Bip01 L Thigh\"}. Clips are mapped (uploads, searches, the clip view's `rig`) and indexed with them; a name the skeleton lacks answers 422"
          propertyNames:
            enum: [pelvis, spine, chest, neck, head, left_clavicle, left_upper_arm, left_forearm, left_hand, right_clavicle, right_upper_arm, right_forearm, right_hand, left_hip, left_knee, left_ankle, left_toe, right_hip, right_knee, right_ankle, right_toe]
          additionalProperties: {type: string}
    FeatureSettings:
      type: object
      additionalProperties: false
      properties:
        body:
          type: string
          enum: [skeleton, canonical]
          description: >-
            `canonical` (the default preset): positions of the 21 joints of the canonical body,
            so the collection takes clips of every rig that maps onto it (no angles with it).
            `skeleton` (the paper preset, and settings stored before this field): every joint
            of the clip's own skeleton, and the collection holds clips of one skeleton
        angles: {type: boolean}
        encoding: {type: string, enum: [degrees, sin_cos]}
        drop_heading: {type: boolean}
        angle_weight: {type: number, exclusiveMinimum: true, minimum: 0}
        positions: {type: boolean}
        position_weight: {type: number, exclusiveMinimum: true, minimum: 0}
        velocities: {type: boolean}
        velocity_weight: {type: number, exclusiveMinimum: true, minimum: 0}
        root_motion: {type: boolean}
        root_motion_weight: {type: number, exclusiveMinimum: true, minimum: 0}
        origin: {type: boolean, description: "With `body: canonical`: the world origin as one more point in the body's heading-free frame"}
        bones: {type: boolean, description: "With `body: canonical`: the direction of each of the canonical body's 20 bones (a unit vector in the body's heading-free frame)"}
        bone_weight: {type: number, exclusiveMinimum: true, minimum: 0}
        proportions: {type: boolean, description: "With `body: canonical`: every pose rebuilt on the canonical body's bone lengths and limb attachments (the shoulders and hips placed in the torso's frame), so a rig's proportions do not separate its clips from other rigs'"}
        trajectory: {type: number, nullable: true, exclusiveMinimum: true, minimum: 0, description: "With `body: canonical`, in seconds: where the pelvis was this long before each frame and will be after it, as two more points in the frame's heading-free frame (a room-free alternative to `origin`); null: none"}
        velocity_span: {type: number, nullable: true, exclusiveMinimum: true, minimum: 0, description: "Seconds each side of a frame that velocities are taken over (whole frames, at least one), so clips of every frame rate get the same smoothing; null: one frame"}
        jump_ratio: {type: number, nullable: true, exclusiveMinimum: true, minimum: 1, description: "Where the pose differences before and after a frame disagree by more than this ratio (a jump: two takes joined, a dropped frame), its velocity is the smaller one-sided difference; null: central differences everywhere"}
    SegmentAnswer:
      type: object
      required: [generation, query, segments]
      properties:
        generation: {type: integer}
        query:
          type: object
          properties:
            frames: {type: integer}
            string: {type: array, items: {type: integer}, description: The query's motion string (pose cluster per run)}
            set: {type: integer, description: The motion set whose HMM best explains the query (among the candidate clips' sets)}
            set_score: {type: number, description: That HMM's log-likelihood per observation of the query}
            id: {type: string, description: "With `segments/similar`: the stored clip the query range is from"}
            start: {type: integer}
            end: {type: integer}
        segments:
          type: array
          description: "Best first (the first 20 by `dtw`, the rest by `distance`); in one clip no two overlap by more than half of the shorter; a range that covers most of a short clip is the whole clip; an end within a tenth of the range's length of a splice (a frame where two recordings were joined: the joints jump) is moved onto it"
          items:
            type: object
            required: [id, name, start, end, start_s, end_s, score, distance]
            properties:
              id: {type: string}
              name: {type: string}
              start: {type: integer, description: First frame of the range in the stored clip}
              end: {type: integer, description: Frame after the range's last (end exclusive)}
              start_s: {type: number, description: "`start` in seconds"}
              end_s: {type: number, description: "`end` in seconds"}
              score: {type: number, description: "Log-likelihood per observation of the range under the HMM of `query.set`"}
              distance: {type: number, description: "Mean subsequence-DTW cost of the query against the range, in the re-ranking features (lower is closer); it orders the hits after the first 20"}
              dtw: {type: number, description: "For the first 20 hits: the whole-range DTW distance of the query and the range (band a tenth of the longer), which orders them"}
    SearchAnswer:
      type: object
      required: [generation, query, sets, clips]
      properties:
        generation: {type: integer}
        query:
          type: object
          properties:
            frames: {type: integer}
            string: {type: array, items: {type: integer}, description: The query's motion string (pose cluster per run)}
            embedding_dims: {type: integer}
            path:
              type: array
              description: "With `path=true`: the query's coordinates in the pose space, one row of `embedding_dims` numbers per `path_stride`-th frame from the first (the pose pipeline's rate; as `index/embedding`'s `coords`)"
              items: {type: array, items: {type: number}}
            path_stride: {type: integer, minimum: 1, description: "With `path=true`: query frames per row of `path` (row i is frame i * path_stride)"}
        sets:
          type: array
          items:
            type: object
            properties:
              set: {type: integer}
              rank: {type: integer}
              score: {type: number, description: The set HMM's log-likelihood per frame of the query}
              size: {type: integer}
              members:
                type: array
                items:
                  type: object
                  properties:
                    id: {type: string}
                    name: {type: string}
                    distance: {type: number, description: "Weighted Levenshtein distance of the motion strings, 0 to 1"}
        clips:
          type: array
          description: The flat ranking without repeats (best first; its head is re-ranked by `dtw` where present)
          items:
            type: object
            properties:
              id: {type: string}
              name: {type: string}
              set: {type: integer}
              distance: {type: number}
              dtw: {type: number, description: DTW distance of the re-ranking sequences}
    Positions:
      type: object
      required: [name, joints, parents, end_sites, source_frames, source_frame_time, stride, frame_time, frames, positions, end_site_positions]
      properties:
        id: {type: string, description: The stored clip's id (absent for POST /positions)}
        name: {type: string}
        joints: {type: array, items: {type: string}, description: Joint names in file order}
        parents:
          type: array
          items: {type: integer, nullable: true}
          description: Each joint's parent index; null for a ROOT
        end_sites: {type: array, items: {type: integer}, description: "The joint each End Site hangs from, End Sites in file order"}
        source_frames: {type: integer}
        source_frame_time: {type: number, description: Seconds per frame of the clip}
        stride: {type: integer, description: Every stride-th frame of the clip is shown}
        frame_time: {type: number, description: Seconds between shown frames (stride x source_frame_time)}
        frames: {type: integer, description: Shown frames}
        positions:
          type: array
          description: "One row per shown frame: x, y, z of every joint in joint order, in the file's units and axes"
          items: {type: array, items: {type: number}}
        end_site_positions:
          type: array
          description: One row per shown frame, x, y, z of every End Site
          items: {type: array, items: {type: number}}
    IndexStatus:
      type: object
      properties:
        state: {type: string, enum: [empty, queued, building, ready, failed]}
        generation: {type: integer, nullable: true}
        stale: {type: boolean, description: Clips changed since the served generation (full or incremental) was written}
        stage: {type: string, nullable: true}
        progress: {type: number, nullable: true, minimum: 0, maximum: 1}
        clips: {type: integer, nullable: true}
        frames: {type: integer, nullable: true}
        landmarks: {type: integer, nullable: true}
        clusters: {type: integer, nullable: true}
        sets: {type: integer, nullable: true}
        built_at: {type: string, nullable: true}
        build_seconds: {type: number, nullable: true}
        peak_bytes:
          type: integer
          nullable: true
          description: >-
            The most heap the last build needed (clips read, pipeline, stored generation)
            above what the server held when it started; null for a generation loaded at
            start-up
        room_free:
          type: boolean
          nullable: true
          description: >-
            Whether the served index re-ranks without the room origin: it was built from
            clips of more than one skeleton with `rerank.mixed` set (the default), so a
            studio's room does not sort clips by studio. The first clip of another skeleton
            is searchable after its incremental step and asks for the full build that
            switches the features.
        last_error: {type: string, nullable: true}
        builds: {type: integer, description: Full builds completed since the server started}
        kind:
          type: string
          nullable: true
          enum: [full, incremental, null]
          description: >-
            full: the served generation was built from every clip; incremental: it is a full
            generation with the clips added and removed since applied on top (an upload is
            searchable without a rebuild)
        incremental_steps: {type: integer, description: Incremental generations written since the server started}
        since_full_build:
          type: object
          nullable: true
          description: The full generation under the served one, and what changed since
          properties:
            generation: {type: integer}
            built_at: {type: string}
            clips: {type: integer, description: Clips the full build was built from}
            added: {type: integer}
            removed: {type: integer}
            steps: {type: integer, description: Incremental generations on top of it}
        next_full_build:
          type: object
          nullable: true
          description: >-
            A full build runs in the background when the clips added and removed since the
            last one exceed a tenth of the clips it was built from, or after 500 incremental
            generations; searches and uploads go on meanwhile
          properties:
            running: {type: boolean}
            due: {type: boolean, description: Asked for or past the rule, and not yet served}
            after_changes: {type: integer, description: Changes (clips added or removed) left before the rule asks for one}
            after_steps: {type: integer, description: Incremental generations left before the rule asks for one}
    Error:
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, message]
          properties:
            code:
              type: string
              description: Stable machine-readable code
              enum: [index_not_ready, query_failed, invalid_bvh, invalid_name, invalid_id, invalid_parameter, invalid_json, invalid_settings, invalid_body, invalid_multipart, invalid_path, payload_too_large, unsupported_media_type, skeleton_mismatch, skeleton_unmapped, mixed_rigs, not_found, collection_not_found, clip_not_found, method_not_allowed, timeout, unauthorized, forbidden, http_error, internal]
            message: {type: string}
            line: {type: integer, description: 1-based line in the BVH file (or JSON body)}
            column: {type: integer, description: 1-based column}
            joint: {type: string, description: The joint concerned}
            file: {type: string, description: The multipart file concerned}
            field: {type: string, description: The parameter or settings field at fault}
            reason: {type: string, description: "Finer stable reason within code, e.g. the BVH error kind (unknown_channel, too_few_frames, ...)"}
    Clip:
      type: object
      required: [id, name, frames, frame_time, joints, duration_s, sha256, created_at, bytes]
      properties:
        id: {type: string, pattern: "^[0-9a-f]{16}$"}
        name: {type: string}
        frames: {type: integer}
        frame_time: {type: number, description: Seconds per frame}
        joints: {type: integer}
        duration_s: {type: number}
        sha256: {type: string, description: Hex SHA-256 of the original bytes}
        created_at: {type: string, format: date-time}
        bytes: {type: integer, description: Size of the original file}
    ClipDetails:
      allOf:
        - $ref: "#/components/schemas/Clip"
        - type: object
          required: [rig]
          properties:
            rig:
              description: >-
                The clip's skeleton mapped onto the 21-joint canonical body, computed from the
                stored clip when it is viewed; null when it does not map (then `rig_error` says
                why: only a collection with skeleton-bound settings, the paper preset, holds such
                a clip)
              nullable: true
              type: object
              required: [family, method, up_axis, sides, joints, mapped]
              properties:
                family: {type: string, enum: [bandai, cmu, mixamo, iclone/cc, biped, xsens, smpl, motionbuilder, unknown], description: A guess at the rig's origin from its joint names}
                method: {type: string, enum: [names, structure, override], description: How the joints were found}
                up_axis: {type: string, enum: ["y", "z"]}
                sides: {type: string, enum: [names, pose, guess], description: Where left and right came from}
                joints: {type: integer, description: Joints of the clip's skeleton}
                mapped:
                  type: object
                  description: Canonical joint (pelvis, left_hip...) -> the skeleton joint's name; optional canonical joints the skeleton lacks are left out
                  additionalProperties: {type: string}
            rig_error: {type: string, description: Why the skeleton does not map (when `rig` is null)}
    UploadedClip:
      allOf:
        - $ref: "#/components/schemas/Clip"
        - type: object
          required: [status]
          properties:
            status: {type: string, enum: [created, existing]}
    UploadedClips:
      type: object
      required: [clips]
      properties:
        clips:
          type: array
          items: {$ref: "#/components/schemas/UploadedClip"}
    Collection:
      type: object
      required: [name, created_at, clips, frames, settings]
      properties:
        name: {type: string}
        created_at: {type: string, format: date-time}
        clips: {type: integer}
        frames: {type: integer}
        skeleton:
          nullable: true
          type: object
          properties:
            joints: {type: integer}
            names: {type: array, items: {type: string}}
            fingerprint: {type: string}
        settings: {type: object, additionalProperties: true}
