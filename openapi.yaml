openapi: 3.1.0
info:
  title: CloudVision
  description: Visual localization of camera-only robots in prebuilt LiDAR maps (docs/api.md).
  version: 1.0.0
paths:
  /healthz:
    get:
      tags:
      - probes
      summary: Liveness
      operationId: healthz
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                additionalProperties: true
                type: object
                title: Response Healthz
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
  /readyz:
    get:
      tags:
      - probes
      summary: 'Readiness: models and maps loaded'
      operationId: readyz
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                additionalProperties: true
                type: object
                title: Response Readyz
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '503':
          description: Service Unavailable
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
  /metrics:
    get:
      tags:
      - probes
      summary: Prometheus metrics
      operationId: metrics
      responses:
        '200':
          description: Successful Response
          content:
            text/plain: {}
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
  /v1/maps:
    post:
      tags:
      - maps
      summary: Upload a map archive; answers with the ingest job
      operationId: create_map
      parameters:
      - name: name
        in: query
        required: false
        schema:
          type: string
          maxLength: 200
          description: display name
          default: ''
          title: Name
        description: display name
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: the same key and body again answer with the first request's map and job (24 h);
            another body with the key is a 409
          title: Idempotency-Key
        description: the same key and body again answer with the first request's map and job (24 h); another
          body with the key is a 409
      responses:
        '202':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapCreated'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Idempotent-Replayed:
              $ref: '#/components/headers/Idempotent-Replayed'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      requestBody:
        required: true
        description: the map archive (format v1, see docs/map-format.md), streamed
        content:
          application/octet-stream:
            schema:
              type: string
              format: binary
          application/zip:
            schema:
              type: string
              format: binary
      security:
      - bearer: []
      - apiKey: []
    get:
      tags:
      - maps
      summary: List maps, oldest first, a page at a time
      operationId: list_maps
      parameters:
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          maximum: 1000
          minimum: 1
          description: items per page
          default: 100
          title: Limit
        description: items per page
      - name: page_token
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            maxLength: 512
          - type: 'null'
          description: next_page_token of the previous page
          title: Page Token
        description: next_page_token of the previous page
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapsPage'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /v1/maps/{map_id}:
    get:
      tags:
      - maps
      summary: Get a map
      operationId: get_map
      parameters:
      - name: map_id
        in: path
        required: true
        schema:
          type: string
          description: map id
          title: Map Id
        description: map id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapPublic'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
    delete:
      tags:
      - maps
      summary: Delete a map (metadata first, then files)
      operationId: delete_map
      parameters:
      - name: map_id
        in: path
        required: true
        schema:
          type: string
          description: map id
          title: Map Id
        description: map id
      responses:
        '204':
          description: Successful Response
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /v1/uploads:
    post:
      tags:
      - uploads
      summary: Start a resumable map upload
      operationId: create_upload
      parameters:
      - name: name
        in: query
        required: false
        schema:
          type: string
          maxLength: 200
          description: display name of the map
          default: ''
          title: Name
        description: display name of the map
      - name: Upload-Length
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: size of the whole archive (bytes)
          title: Upload-Length
        description: size of the whole archive (bytes)
      responses:
        '201':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/UploadPublic'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Location:
              $ref: '#/components/headers/Location'
            Upload-Offset:
              $ref: '#/components/headers/Upload-Offset'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /v1/uploads/{upload_id}:
    get:
      tags:
      - uploads
      summary: Where an upload stands
      operationId: get_upload
      parameters:
      - name: upload_id
        in: path
        required: true
        schema:
          type: string
          title: Upload Id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/UploadPublic'
          headers:
            Upload-Offset:
              $ref: '#/components/headers/Upload-Offset'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
    patch:
      tags:
      - uploads
      summary: Append the next bytes of an upload at Upload-Offset
      operationId: append_upload
      parameters:
      - name: upload_id
        in: path
        required: true
        schema:
          type: string
          title: Upload Id
      - name: Upload-Offset
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: the upload's current offset
          title: Upload-Offset
        description: the upload's current offset
      responses:
        '204':
          description: Successful Response
          headers:
            Upload-Offset:
              $ref: '#/components/headers/Upload-Offset'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      requestBody:
        required: true
        description: the next bytes
        content:
          application/offset+octet-stream:
            schema:
              type: string
              format: binary
          application/octet-stream:
            schema:
              type: string
              format: binary
      security:
      - bearer: []
      - apiKey: []
    delete:
      tags:
      - uploads
      summary: Abandon an upload
      operationId: delete_upload
      parameters:
      - name: upload_id
        in: path
        required: true
        schema:
          type: string
          title: Upload Id
      responses:
        '204':
          description: Successful Response
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /v1/uploads/{upload_id}/commit:
    post:
      tags:
      - uploads
      summary: 'Finish an upload: the map archive is checked and ingested'
      operationId: commit_upload
      parameters:
      - name: upload_id
        in: path
        required: true
        schema:
          type: string
          title: Upload Id
      - name: sha256
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            pattern: ^[0-9a-fA-F]{64}$
          - type: 'null'
          description: SHA-256 of the whole archive, checked
          title: Sha256
        description: SHA-256 of the whole archive, checked
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          description: as for POST /v1/maps
          title: Idempotency-Key
        description: as for POST /v1/maps
      responses:
        '202':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapCreated'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Idempotent-Replayed:
              $ref: '#/components/headers/Idempotent-Replayed'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /v1/jobs:
    get:
      tags:
      - jobs
      summary: List jobs, oldest first, a page at a time
      operationId: list_jobs
      parameters:
      - name: limit
        in: query
        required: false
        schema:
          type: integer
          maximum: 1000
          minimum: 1
          description: items per page
          default: 100
          title: Limit
        description: items per page
      - name: page_token
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            maxLength: 512
          - type: 'null'
          description: next_page_token of the previous page
          title: Page Token
        description: next_page_token of the previous page
      - name: state
        in: query
        required: false
        schema:
          anyOf:
          - type: array
            items:
              enum:
              - queued
              - running
              - succeeded
              - failed
              type: string
          - type: 'null'
          description: only jobs in these states (repeat the parameter for several)
          title: State
        description: only jobs in these states (repeat the parameter for several)
      - name: map_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            maxLength: 64
          - type: 'null'
          description: only this map's jobs
          title: Map Id
        description: only this map's jobs
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobsPage'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /v1/jobs/{job_id}:
    get:
      tags:
      - jobs
      summary: Get a job
      operationId: get_job
      parameters:
      - name: job_id
        in: path
        required: true
        schema:
          type: string
          description: job id
          title: Job Id
        description: job id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobPublic'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /v1/maps/{map_id}/localize:
    post:
      tags:
      - localize
      summary: Localize a camera image in a map (200 also when not localized)
      operationId: localize
      parameters:
      - name: map_id
        in: path
        required: true
        schema:
          type: string
          description: map id
          title: Map Id
        description: map id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/LocalizeResponse'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Bad Request
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '408':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Timeout
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '413':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Request Entity Too Large
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '415':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unsupported Media Type
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Service Unavailable
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              type: object
              required:
              - image
              - request
              properties:
                image:
                  type: string
                  format: binary
                  description: the query image, JPEG or PNG
                request:
                  $ref: '#/components/schemas/LocalizeRequest'
                  description: JSON text (camera, timestamp, prior, options)
            encoding:
              request:
                contentType: application/json
      security:
      - bearer: []
      - apiKey: []
  /v1/maps/{map_id}/verify:
    post:
      tags:
      - maps
      summary: Verify a map's files again (admin); an unhealthy map that verifies is ready again
      operationId: verify_map
      parameters:
      - name: map_id
        in: path
        required: true
        schema:
          type: string
          description: map id
          title: Map Id
        description: map id
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapPublic'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '422':
          description: Validation Error
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HTTPValidationError'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
      security:
      - bearer: []
      - apiKey: []
  /viewer/api/maps/{map_id}/bev:
    get:
      tags:
      - viewer
      summary: Bird's-eye view of a map (viewer)
      operationId: map_bev
      parameters:
      - name: map_id
        in: path
        required: true
        schema:
          type: string
          description: map id
          title: Map Id
        description: map id
      - name: max_points
        in: query
        required: false
        schema:
          type: integer
          maximum: 50000
          minimum: 1
          default: 5000
          title: Max Points
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                type: object
                additionalProperties: true
                title: Response Map Bev
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unauthorized
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '403':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Forbidden
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '404':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Not Found
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '409':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Conflict
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
        '422':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Unprocessable Entity
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '503':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
          description: Service Unavailable
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
components:
  schemas:
    Bounds:
      properties:
        min:
          items:
            type: number
          type: array
          title: Min
        max:
          items:
            type: number
          type: array
          title: Max
      type: object
      required:
      - min
      - max
      title: Bounds
    ErrorBody:
      properties:
        error:
          $ref: '#/components/schemas/ErrorDetail'
      type: object
      required:
      - error
      title: ErrorBody
    ErrorDetail:
      properties:
        code:
          type: string
          title: Code
        message:
          type: string
          title: Message
        request_id:
          type: string
          title: Request Id
      type: object
      required:
      - code
      - message
      - request_id
      title: ErrorDetail
    HTTPValidationError:
      properties:
        detail:
          items:
            $ref: '#/components/schemas/ValidationError'
          type: array
          title: Detail
      type: object
      title: HTTPValidationError
    JobPublic:
      properties:
        job_id:
          type: string
          title: Job Id
        kind:
          type: string
          const: ingest
          title: Kind
        map_id:
          type: string
          title: Map Id
        state:
          type: string
          enum:
          - queued
          - running
          - succeeded
          - failed
          title: State
        progress:
          type: number
          maximum: 1.0
          minimum: 0.0
          title: Progress
        message:
          type: string
          title: Message
        created_at:
          type: number
          title: Created At
        updated_at:
          type: number
          title: Updated At
      type: object
      required:
      - job_id
      - kind
      - map_id
      - state
      - progress
      - message
      - created_at
      - updated_at
      title: JobPublic
    JobsPage:
      properties:
        jobs:
          items:
            $ref: '#/components/schemas/JobPublic'
          type: array
          title: Jobs
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
      type: object
      required:
      - jobs
      title: JobsPage
    LocalizeResponse:
      properties:
        status:
          type: string
          enum:
          - localized
          - not_localized
          title: Status
        request_id:
          type: string
          title: Request Id
        map_id:
          type: string
          title: Map Id
        timestamp:
          anyOf:
          - type: number
          - type: 'null'
          title: Timestamp
        T_map_cam:
          anyOf:
          - $ref: '#/components/schemas/PoseOut'
          - type: 'null'
        covariance:
          anyOf:
          - items:
              type: number
            type: array
          - type: 'null'
          title: Covariance
          description: row-major 6x6 over x, y, z, rot_x, rot_y, rot_z (left perturbation)
        confidence:
          type: number
          title: Confidence
        references:
          items:
            type: string
          type: array
          title: References
        num_points:
          type: integer
          title: Num Points
        timings_ms:
          additionalProperties:
            type: number
          type: object
          title: Timings Ms
        message:
          type: string
          title: Message
        T_map_cam_alternative:
          anyOf:
          - $ref: '#/components/schemas/PoseOut'
          - type: 'null'
          description: 'with a localized pose whose verdict was ambiguous (another place as well supported:
            confidence <= 0.5, so only a request with min_confidence <= 0.5 gets one), that other place''s
            pose; else null'
      type: object
      required:
      - status
      - request_id
      - map_id
      - timestamp
      - T_map_cam
      - covariance
      - confidence
      - references
      - num_points
      - timings_ms
      - message
      title: LocalizeResponse
    MapCreated:
      properties:
        job:
          $ref: '#/components/schemas/JobPublic'
        map_id:
          type: string
          title: Map Id
      type: object
      required:
      - job
      - map_id
      title: MapCreated
    MapPublic:
      properties:
        map_id:
          type: string
          title: Map Id
        name:
          type: string
          title: Name
        state:
          type: string
          enum:
          - ingesting
          - ready
          - failed
          - unhealthy
          title: State
        created_at:
          type: number
          title: Created At
        num_points:
          type: integer
          title: Num Points
        num_images:
          type: integer
          title: Num Images
        bounds:
          anyOf:
          - $ref: '#/components/schemas/Bounds'
          - type: 'null'
        metadata:
          additionalProperties: true
          type: object
          title: Metadata
        message:
          type: string
          title: Message
      type: object
      required:
      - map_id
      - name
      - state
      - created_at
      - num_points
      - num_images
      - bounds
      - metadata
      - message
      title: MapPublic
    MapsPage:
      properties:
        maps:
          items:
            $ref: '#/components/schemas/MapPublic'
          type: array
          title: Maps
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
      type: object
      required:
      - maps
      title: MapsPage
    PoseOut:
      properties:
        translation:
          items:
            type: number
          type: array
          title: Translation
        rotation:
          $ref: '#/components/schemas/Quaternion'
      type: object
      required:
      - translation
      - rotation
      title: PoseOut
    Quaternion:
      properties:
        x:
          type: number
          title: X
        y:
          type: number
          title: Y
        z:
          type: number
          title: Z
        w:
          type: number
          title: W
      additionalProperties: false
      type: object
      required:
      - x
      - y
      - z
      - w
      title: Quaternion
    UploadPublic:
      properties:
        upload_id:
          type: string
          title: Upload Id
        offset:
          type: integer
          title: Offset
        length:
          type: integer
          title: Length
        expires_at:
          type: number
          title: Expires At
        committed:
          type: boolean
          title: Committed
        map_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Map Id
        job_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Job Id
      type: object
      required:
      - upload_id
      - offset
      - length
      - expires_at
      - committed
      title: UploadPublic
    ValidationError:
      properties:
        loc:
          items:
            anyOf:
            - type: string
            - type: integer
          type: array
          title: Location
        msg:
          type: string
          title: Message
        type:
          type: string
          title: Error Type
        input:
          title: Input
        ctx:
          type: object
          title: Context
      type: object
      required:
      - loc
      - msg
      - type
      title: ValidationError
    CameraIn:
      additionalProperties: false
      properties:
        model:
          maxLength: 32
          title: Model
          type: string
        width:
          exclusiveMinimum: 0
          maximum: 65535
          title: Width
          type: integer
        height:
          exclusiveMinimum: 0
          maximum: 65535
          title: Height
          type: integer
        params:
          items:
            type: number
          maxItems: 16
          title: Params
          type: array
      required:
      - model
      - width
      - height
      - params
      title: CameraIn
      type: object
    LocalizeOptions:
      additionalProperties: false
      properties:
        top_k:
          anyOf:
          - maximum: 50
            minimum: 1
            type: integer
          - type: 'null'
          default: null
          description: references retrieved
          title: Top K
        min_confidence:
          anyOf:
          - ge: 0
            le: 1
            type: number
          - type: 'null'
          default: null
          description: 'accept a pose only if its confidence (the probability that it is within 25 cm
            and 5 deg) is at least this; default: the server''s (trade recall for safety per request)'
          title: Min Confidence
        deadline_ms:
          anyOf:
          - gt: 0
            le: 600000
            type: number
          - type: 'null'
          default: null
          description: 'time budget of the query in the engine: no new alignment starts after it, and
            the best pose so far is verified (or not_localized, details.deadline_reached); default: the
            server''s (CLOUDVISION_ENGINE deadline_ms, none unless set)'
          title: Deadline Ms
        preset:
          anyOf:
          - enum:
            - default
            - fast
            - wide_baseline
            type: string
          - type: 'null'
          default: null
          description: 'the engine preset for this query (server/engine/config.py PRESETS: fast tries
            fewer references and starting poses, wide_baseline more); default: the server''s'
          title: Preset
      title: LocalizeOptions
      type: object
    PriorIn:
      additionalProperties: false
      properties:
        translation:
          items:
            type: number
          maxItems: 3
          minItems: 3
          title: Translation
          type: array
        rotation:
          $ref: '#/components/schemas/Quaternion'
        sigma_translation_m:
          exclusiveMinimum: 0
          title: Sigma Translation M
          type: number
        sigma_rotation_deg:
          exclusiveMinimum: 0
          title: Sigma Rotation Deg
          type: number
      required:
      - translation
      - rotation
      - sigma_translation_m
      - sigma_rotation_deg
      title: PriorIn
      type: object
    LocalizeRequest:
      additionalProperties: false
      properties:
        camera:
          $ref: '#/components/schemas/CameraIn'
        timestamp:
          anyOf:
          - type: number
          - type: 'null'
          default: null
          title: Timestamp
        prior:
          anyOf:
          - $ref: '#/components/schemas/PriorIn'
          - type: 'null'
          default: null
        options:
          anyOf:
          - $ref: '#/components/schemas/LocalizeOptions'
          - type: 'null'
          default: null
      required:
      - camera
      title: LocalizeRequest
      type: object
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
    apiKey:
      type: apiKey
      in: header
      name: X-API-Key
  headers:
    X-Request-ID:
      description: the request's id (echoed when the client sent a valid one)
      schema:
        type: string
    Retry-After:
      description: seconds to wait before retrying
      schema:
        type: integer
    Idempotent-Replayed:
      description: '''true'' when the answer is the one of an earlier request with the same Idempotency-Key
        (or upload)'
      schema:
        type: string
        enum:
        - 'true'
    Location:
      description: the new upload's URL
      schema:
        type: string
    Upload-Offset:
      description: bytes of the upload received so far
      schema:
        type: integer
