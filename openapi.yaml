openapi: 3.0.3
info:
  title: mrta allocation service
  version: 0.1.0
  description: |
    Multi-robot task allocation on grid maps. Register a map, then either solve an instance
    in one call or run a live session: create it with the fleet's robots and tasks (every robot
    gets its first task), then post an `idle` event each time a robot finishes and get its next
    task. Other events keep the session in step with the fleet: tasks added or cancelled, robots
    joining or leaving, capacities changing, map cells blocked or freed. Errors are JSON `{"error": {"code", "message", "field"}}`; past the concurrency limit
    the server answers 503 with `Retry-After`.

    Authentication: on a server with a keys file (`mrta serve --keys`), every `/v1` request
    carries `Authorization: Bearer KEY` (`mrta keys new` makes keys); without one, or with an
    unknown key, it gets 401 `unauthenticated` and a `WWW-Authenticate: Bearer` header. A key
    acts for its tenant: a tenant's sessions are invisible to every other tenant (404, as for
    an id that does not exist), and so are its uploaded maps (two tenants may upload different
    maps under one id). Bundled maps are shared and read-only: `cells_changed` on one makes a
    copy that only the changing tenant's sessions use. A server without keys serves one
    anonymous tenant, on loopback addresses only.

    JSON bodies are strict: one JSON value and nothing after it, no key twice in an object
    (400 naming the field otherwise). JSON routes take `Content-Type: application/json` (or a
    `+json` type); another type is 415, and a body without a Content-Type is read as JSON. A
    method a path does not take is 405, with the JSON error body and an `Allow` header.
security:
  - bearer: []
paths:
  /healthz:
    get:
      operationId: getHealth
      summary: Liveness
      security: []
      responses:
        "200":
          description: The process is up
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Health"}
  /readyz:
    get:
      operationId: getReady
      summary: Readiness (maps registered; whether the default model loaded)
      security: []
      responses:
        "200":
          description: Ready
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Ready"}
        "503":
          description: No map registered
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Ready"}
  /metrics:
    get:
      operationId: getMetrics
      summary: Prometheus metrics (decision latency, requests, cache, sessions, inference provider)
      description: Open to loopback clients by default (`metrics_access`); others need a key.
      security: [{}, {bearer: []}]
      responses:
        "200":
          description: Prometheus text exposition format 0.0.4
          content:
            text/plain:
              schema: {type: string}
  /v1/maps:
    get:
      operationId: listMaps
      summary: Every registered map
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The maps
          content:
            application/json:
              schema:
                type: object
                required: [maps]
                properties:
                  maps:
                    type: array
                    items: {$ref: "#/components/schemas/Map"}
    post:
      operationId: uploadMap
      summary: Register a MovingAI map
      parameters:
        - name: id
          in: query
          required: false
          description: The id to register it under (default `map-` + its content fingerprint)
          schema: {type: string}
      requestBody:
        required: true
        content:
          text/plain:
            schema: {type: string, minLength: 1, description: MovingAI .map text}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "201":
          description: Registered
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Map"}
        "200":
          description: The same map was already registered under this id
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Map"}
        "400": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Quota"}
  /v1/maps/{id}:
    get:
      operationId: getMap
      summary: One map
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The map
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Map"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    delete:
      operationId: deleteMap
      summary: Delete your uploaded map, or reset your changes to a bundled one
      description: |
        An uploaded map is no longer found (404); a bundled map you changed (`cells_changed`
        made a copy of your own) is the bundled one again for you. Not while a session of
        yours runs on it (409 failed_precondition, naming them: end them first). A bundled map
        you did not change cannot be deleted: 409 failed_precondition.
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "204": {description: Deleted, or reset}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/policies:
    get:
      operationId: listPolicies
      summary: The policies on offer (heuristics and every model with a valid card)
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The policies
          content:
            application/json:
              schema:
                type: object
                required: [default, session_default, policies]
                properties:
                  default: {type: string, description: "The policy of a solve that names none (the bundled model)"}
                  session_default: {type: string, description: "The policy of a new session that names none (a plan with its default options)"}
                  policies:
                    type: array
                    items: {$ref: "#/components/schemas/Policy"}
  /v1/solve:
    post:
      operationId: solve
      summary: Run the simulator to the end with a policy and return the schedule (with budget_ms, the best schedule found in that time)
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/SolveRequest"}
            example: {map_id: maze-100-c10, policy: edf, connectivity: 8, speed: 4.0, payload_types: 1,
              robots: [{id: r0, cell: [73, 47], capacity: [1.97]}, {id: r1, cell: [65, 87], capacity: [1.37]}],
              tasks: [{id: t0, cell: [64, 45], workload: 12.3, payload: 0, deadline: 319.7},
                      {id: t1, cell: [62, 68], workload: 11.9, payload: 0, deadline: 144.8},
                      {id: t2, cell: [85, 69], workload: 10.7, payload: 0, deadline: 139.1}]}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The schedule
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Schedule"}
        "400": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/sessions:
    post:
      operationId: createSession
      summary: Create a live session; every robot is idle at time 0 and gets its first task
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/InstanceRequest"}
            example: {map_id: maze-100-c10, policy: edf, connectivity: 8, speed: 4.0, payload_types: 1,
              robots: [{id: r0, cell: [73, 47], capacity: [1.97]}, {id: r1, cell: [65, 87], capacity: [1.37]}],
              tasks: [{id: t0, cell: [64, 45], workload: 12.3, payload: 0, deadline: 319.7},
                      {id: t1, cell: [62, 68], workload: 11.9, payload: 0, deadline: 144.8},
                      {id: t2, cell: [85, 69], workload: 10.7, payload: 0, deadline: 139.1}]}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "201":
          description: Created
          content:
            application/json:
              schema: {$ref: "#/components/schemas/SessionCreated"}
          links:
            GetSession:
              operationId: getSession
              parameters: {id: "$response.body#/id"}
              description: The session just created
            DeleteSession:
              operationId: deleteSession
              parameters: {id: "$response.body#/id"}
            PostEvent:
              operationId: postEvent
              parameters: {id: "$response.body#/id"}
              description: Events for the session just created
        "400": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Quota"}
    get:
      operationId: listSessions
      summary: Your sessions, with how each goes so far
      description: |
        Every session of the caller's tenant (oldest first with a store), each with its map,
        policy, clock and task counts; a session held by another replica is read from the store.
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The sessions
          content:
            application/json:
              schema:
                type: object
                required: [sessions]
                properties:
                  sessions:
                    type: array
                    items: {$ref: "#/components/schemas/SessionSummary"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/sessions/{id}:
    get:
      operationId: getSession
      summary: The session's state and its schedule so far
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The session
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Session"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    delete:
      operationId: deleteSession
      summary: End the session
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "204": {description: Deleted}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/sessions/{id}/forecast:
    get:
      operationId: getForecast
      summary: The rest of the episode as the session's own policy would play it from now
      description: |
        Played on a copy of the session's state by a fresh copy of its policy: the session is
        unchanged. Robots keep their current tasks; every pending task gets the robot expected to
        take it, its predicted finish and its slack (deadline minus finish, negative when late).
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The forecast
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Forecast"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/sessions/{id}/routes:
    get:
      operationId: getRoutes
      summary: Every robot's current route on the grid, for robots on a task
      description: |
        From the cell the robot set out from to its task's cell, both included, on the session's
        map revision: a shortest path (along decreasing distance in the task's distance field).
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The routes
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Routes"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/sessions/{id}/map:
    get:
      operationId: getSessionMap
      summary: The grid the session runs on now, for drawing it
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The grid
          content:
            application/json:
              schema: {$ref: "#/components/schemas/SessionMap"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/sessions/{id}/watch:
    get:
      operationId: watchSession
      summary: The session's changes as they happen, as server-sent events (for viewers)
      description: |
        A `text/event-stream` that stays open. Each message has an `event:` name and JSON `data:`:
        `hello` `{session, seq}` first (the number of the last event the session accepted);
        then, with `history=N`, the session's last N changes from its log, and with
        `Last-Event-ID`, the changes after it; then a `change` `{seq, event, assignments}` for
        each event accepted from then on (its SSE `id` is `seq`; a retried event is not a
        change); for a policy that keeps a plan (`plan`), a `plan` `{session, seq, plan}` each
        time a search between events lands a better plan (`plan` as in the session's view; no
        SSE `id`); `resync` `{reason}` when the viewer missed changes (it fell behind
        limits.watch_buffer, reconnected more than 200 changes behind, or without a store, or
        another replica accepted events, seen within 5 s): read the session again; `gone`
        when the session is deleted or expires and `closing` when the server shuts down or the
        stream's time is up (limits.watch_lifetime_s, an hour: reconnect with Last-Event-ID), after
        which the stream ends. A slow viewer never slows the session. At most limits.viewers
        streams are open at once (past it, 503 with Retry-After).
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
        - name: history
          in: query
          required: false
          description: How many of the session's latest changes to send after the hello (from the store; none with `--store memory`)
          schema: {type: integer, minimum: 0, maximum: 200, default: 0}
        - name: Last-Event-ID
          in: header
          required: false
          description: The `seq` of the last change a reconnecting viewer got
          schema: {type: string, pattern: "^[0-9]{1,19}$"}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The stream of changes
          content:
            text/event-stream:
              schema:
                type: object
                description: One server-sent event; `data` is JSON as described above
                required: [event, data]
                properties:
                  event: {type: string, enum: [hello, change, plan, resync, gone, closing]}
                  data: {type: string}
                  id: {type: string}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/sessions/{id}/events:
    post:
      operationId: postEvent
      summary: Tell the session what happened; the answer holds the assignments it produced
      description: |
        Safe to retry with an event id (`event_id` in the body, or the `Idempotency-Key`
        header): a repeat gets the recorded reply and changes nothing; the same id with another
        event is refused (422 idempotency_key_reused). A session keeps its ids for its whole
        life, at most limits.event_ids (100,000 by default; past it, 413). Without an id, a
        repeated idle report is stale (409 stale_event, with the robot's current assignment).
      parameters:
        - {name: id, in: path, required: true, schema: {type: string}}
        - name: Idempotency-Key
          in: header
          required: false
          description: The event id, when the body has none (both given, they must be equal)
          schema: {type: string, minLength: 1, maxLength: 200}
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/Event"}
      responses:
        "401": {$ref: "#/components/responses/Unauthenticated"}
        "200":
          description: The assignments
          content:
            application/json:
              schema:
                type: object
                required: [assignments, done]
                properties:
                  assignments:
                    type: array
                    items: {$ref: "#/components/schemas/Assignment"}
                  done:
                    type: boolean
                    description: "Nothing left to do now: every robot was told there is no task for it (or left); an event that brings work may start the session again"
        "400": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Quota"}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: An API key from `mrta keys new`
  responses:
    Error:
      description: A refused request
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    Quota:
      description: A quota of the tenant's is used up (code `quota_exceeded`; the message names it)
      headers:
        Retry-After:
          schema: {type: integer, description: Seconds before a retry may succeed}
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
    Unauthenticated:
      description: No API key, or one the server does not know (code `unauthenticated`)
      headers:
        WWW-Authenticate:
          schema: {type: string, example: 'Bearer realm="mrta"'}
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
  schemas:
    Health:
      type: object
      required: [status]
      properties:
        status: {type: string}
    Ready:
      type: object
      required: [maps, model_loaded, default_policy]
      properties:
        maps: {type: integer}
        model_loaded: {type: boolean}
        default_policy: {type: string}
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
              enum: [invalid_argument, not_found, already_exists, failed_precondition, stale_event, idempotency_key_reused, too_large, resource_exhausted, quota_exceeded, deadline_exceeded, request_timeout, unauthenticated, unsupported_media_type, method_not_allowed, policy_mismatch, unavailable, internal]
            message: {type: string}
            field: {type: string, description: "The offending field, e.g. tasks[3].deadline"}
            current:
              description: "With stale_event: what the robot was last told (its current assignment)"
              allOf: [{$ref: "#/components/schemas/Assignment"}]
    Cell:
      type: array
      description: "[x, y]: column, row, origin top-left"
      items: {type: integer, minimum: 0}
      minItems: 2
      maxItems: 2
    Map:
      type: object
      required: [id, revision, width, height, free_cells, source]
      properties:
        id: {type: string}
        revision: {type: string, description: Content fingerprint (hex)}
        width: {type: integer}
        height: {type: integer}
        free_cells: {type: integer}
        source:
          type: string
          enum: [bundled, uploaded, copy]
          description: "copy: your changed copy of a bundled map (`cells_changed` made it), which your sessions and requests use until DELETE /v1/maps/{id} resets it"
        copy_of:
          type: object
          description: A copy's bundled map, and the cells changed since
          required: [id, revision, blocked, freed]
          properties:
            id: {type: string}
            revision: {type: string}
            blocked: {type: array, items: {$ref: "#/components/schemas/Cell"}}
            freed: {type: array, items: {$ref: "#/components/schemas/Cell"}}
    Policy:
      type: object
      required: [name, kind]
      properties:
        name: {type: string}
        kind: {type: string, enum: [heuristic, model, rollout, plan]}
        payload_types: {type: integer}
        validation_success_rate: {type: number}
        options:
          type: object
          description: "The options a name may add after a colon (rollout:KEY=VALUE,..., plan:KEY=VALUE,...), each with its default and help"
          additionalProperties:
            type: object
            required: [help]
            properties:
              default: {nullable: true}
              help: {type: string}
    Robot:
      type: object
      required: [id, cell, capacity]
      properties:
        id: {type: string, minLength: 1}
        cell: {$ref: "#/components/schemas/Cell"}
        capacity: {type: array, items: {type: number, minimum: 0, maximum: 1.0e+9}, description: "Work per time unit per payload type: 0 (not equipped) or in [1e-3, 1e+9]"}
    Task:
      type: object
      required: [id, cell, workload, payload, deadline]
      properties:
        id: {type: string, minLength: 1}
        cell: {$ref: "#/components/schemas/Cell"}
        workload: {type: number, minimum: 1.0e-6, maximum: 1.0e+9}
        payload: {type: integer, minimum: 0}
        deadline: {type: number, minimum: 1.0e-6, maximum: 1.0e+12}
        robots: {$ref: "#/components/schemas/AllowedRobots"}
        priority: {$ref: "#/components/schemas/Priority"}
    AllowedRobots:
      type: array
      minItems: 1
      uniqueItems: true
      items: {type: string}
      nullable: true
      description: "Only these robots (ids of the session's robots) may take the task; one id pins it to that robot. Absent or null: any robot equipped for its payload. A task none of whose robots can serve it is unservable (a warning), like one no robot is equipped for."
    Priority:
      type: number
      minimum: 1.0e-6
      maximum: 1.0e+6
      default: 1
      description: "The task's weight in weighted_success_rate. The heuristics use it (EDF breaks deadline ties by it, BiG-MRTA's incentive scales with it, the rollout and the anytime search count on-time tasks by it); the learned models ignore it."
    InstanceRequest:
      type: object
      required: [map_id, speed, payload_types, robots, tasks]
      properties:
        map_id: {type: string}
        policy: {type: string, minLength: 1, nullable: true, description: "A name from /v1/policies (absent or null: for a solve the bundled model that fits the payload types, else edf; for a session the plan with its default options, /v1/policies' session_default); rollout takes options after a colon, e.g. rollout:guide=e2an-basic,base=bigmrta,k=4,budget_ms=20"}
        seed: {type: integer, minimum: 0, description: For policies that sample (default 0)}
        connectivity: {type: integer, enum: [4, 8]}
        speed: {type: number, minimum: 1.0e-3, maximum: 1.0e+6, description: Cells per time unit}
        payload_types: {type: integer, minimum: 1, description: "Robots' capacity lists have one entry per payload type, and tasks' payloads are below it"}
        robots: {type: array, minItems: 1, items: {$ref: "#/components/schemas/Robot"}}
        tasks: {type: array, minItems: 1, items: {$ref: "#/components/schemas/Task"}}
    SolveRequest:
      allOf:
        - {$ref: "#/components/schemas/InstanceRequest"}
        - type: object
          properties:
            budget_ms: {type: number, exclusiveMinimum: true, minimum: 0, maximum: 60000, description: "Answer within this many milliseconds, counted from the request's arrival (distances included), with the best schedule found by then: the episodes of edf (always played to its end: the floor) and bigmrta first, then the policy's greedy episode when it fits what is left (given up at the end of the budget otherwise), then rollouts guided by the policy over bigmrta, then local search on the task sequences. The answer comes within the budget plus one decision of the step under way; search says how the time was spent and what was given up. It must end before the request times out (limits.request_timeout_ms, 30 s by default)"}
    Visit:
      type: object
      required: [task, arrive, start, finish, on_time]
      properties:
        task: {type: string}
        arrive: {type: number}
        start: {type: number}
        finish: {type: number}
        on_time: {type: boolean}
    Schedule:
      type: object
      required: [policy, robots, unassigned, success, tasks, success_rate, weighted_success_rate, reward]
      properties:
        policy: {type: string}
        robots:
          type: array
          items:
            type: object
            required: [id, visits]
            properties:
              id: {type: string}
              visits: {type: array, items: {$ref: "#/components/schemas/Visit"}}
        unassigned: {type: array, items: {type: string}}
        success: {type: integer}
        tasks: {type: integer}
        success_rate: {type: number}
        weighted_success_rate: {type: number, description: "The priorities of the tasks done on time over the sum of every task's priority; success_rate when every priority is 1"}
        reward: {type: number}
        search:
          type: object
          description: Only with budget_ms
          required: [budget_ms, spent_ms, attempts, best, cancelled]
          properties:
            budget_ms: {type: number}
            spent_ms: {type: number, description: From the request's arrival to the answer}
            best: {type: integer, description: The index in attempts of the schedule returned}
            attempts:
              type: array
              items:
                type: object
                required: [method, success, weighted_success_rate, reward, at_ms, ms]
                properties:
                  method: {type: string, description: "edf, bigmrta (those heuristics' episodes, first), greedy (the policy's own episode; a heuristic's is its greedy one), rollout k=K, or local search: N moves, M better"}
                  success: {type: integer}
                  weighted_success_rate: {type: number, description: The search keeps the attempt with the most priority on time, then the best reward}
                  reward: {type: number}
                  at_ms: {type: number, description: When it was done, from the request's arrival}
                  ms: {type: number, description: How long it took}
            cancelled:
              type: array
              description: Episodes given up when the budget ran out
              items:
                type: object
                required: [method, ms]
                properties:
                  method: {type: string}
                  ms: {type: number, description: How long it ran before it was given up}
    Assignment:
      type: object
      required: [robot, task, time]
      properties:
        robot: {type: string}
        task: {type: string, nullable: true, description: null when the robot has nothing left to do}
        time: {type: number, description: When the robot was told}
        arrive: {type: number}
        finish: {type: number}
        on_time: {type: boolean}
    SessionCreated:
      type: object
      required: [id, map_id, policy, assignments]
      properties:
        id: {type: string}
        map_id: {type: string}
        policy: {type: string}
        assignments: {type: array, items: {$ref: "#/components/schemas/Assignment"}}
    Routes:
      type: object
      required: [robots]
      properties:
        robots:
          type: array
          items:
            type: object
            required: [robot, task, route]
            properties:
              robot: {type: string}
              task: {type: string}
              route: {type: array, items: {$ref: "#/components/schemas/Cell"}}
    Forecast:
      type: object
      required: [policy, tasks, robots, on_time, late, unassigned]
      properties:
        policy: {type: string}
        tasks:
          type: array
          description: Every pending task a robot is expected to take, by predicted finish
          items:
            type: object
            required: [task, robot, arrive, finish, deadline, on_time, slack]
            properties:
              task: {type: string}
              robot: {type: string, description: The robot expected to take it}
              arrive: {type: number}
              finish: {type: number}
              deadline: {type: number}
              on_time: {type: boolean}
              slack: {type: number, description: "deadline - finish: negative when late"}
        robots:
          type: array
          items:
            type: object
            required: [robot, current, sequence, free_at]
            properties:
              robot: {type: string}
              current: {type: string, nullable: true, description: The task it is on now (or last did)}
              sequence: {type: array, items: {type: string}, description: The pending tasks it is expected to take, in order}
              free_at: {type: number, description: When it is expected to be done with all of them}
        on_time: {type: integer, minimum: 0}
        late: {type: integer, minimum: 0}
        unassigned: {type: array, items: {type: string}, description: Pending tasks no robot is expected to take}
    Session:
      type: object
      required: [id, map_id, map_revision, policy, time, seq, pending_tasks, done, robots, tasks, schedule]
      properties:
        id: {type: string}
        map_id: {type: string}
        map_revision: {type: string, description: The map revision the session's distances come from}
        policy: {type: string}
        time: {type: number, description: "The latest time an accepted event carried (0 before any)"}
        seq: {type: integer, description: How many events the session accepted}
        last_decision_ms: {type: number, nullable: true, description: "How long the policy took over the session's last decision, on the replica that answers (null before one there)"}
        plan:
          type: object
          description: "For a policy that keeps a plan (plan), what it comes to as of its last decision or improvement on the replica that answers (absent before one there)"
          required: [predicted_on_time, tasks, improved_at, searched_ms, improvements]
          properties:
            predicted_on_time: {type: number, minimum: 0, maximum: 1, description: "The share of the session's tasks (by priority) done on time, or planned to be"}
            tasks: {type: integer, minimum: 0, description: Pending tasks in the plan}
            improved_at: {type: number, description: "The fleet's time at the decision whose state a search last changed the plan from (its first search, a decision's, or one between events after it)"}
            searched_ms: {type: number, minimum: 0, description: "How long searches have worked on the plan on this replica, in milliseconds (between events too: [improve])"}
            improvements: {type: integer, minimum: 0, description: "The searches that changed it (the first counts)"}
        pending_tasks: {type: integer}
        done: {type: boolean, description: "Nothing left to do now: every robot was told there is no task for it (or left)"}
        tasks:
          type: array
          description: Every task of the session (a cancelled one leaves)
          items: {$ref: "#/components/schemas/Task"}
        robots:
          type: array
          items:
            type: object
            required: [id, cell, from, since, time, active, status, task]
            properties:
              id: {type: string}
              cell:
                allOf: [{$ref: "#/components/schemas/Cell"}]
                description: Where the robot waits, or the cell of the task it is heading to or doing
              from:
                allOf: [{$ref: "#/components/schemas/Cell"}]
                description: "Where it set out from for its current task: the cell it last reported (idle with a cell, robot_joined), else the cell of the task it did before. Its route, the check of which robots a cells_changed cuts off and its forecast start here. Where it waits, when waiting"
              since: {type: number, description: "When it set out (was told its current task), or was told there is nothing for it"}
              time: {type: number, description: "When it is next idle: its current task's expected finish (or when it became idle, when waiting)"}
              active: {type: boolean}
              status:
                type: string
                enum: [assigned, waiting, left]
                description: "assigned: on a task or done with it; waiting: told there is nothing to do (an event that brings work wakes it); left: left the fleet"
              task: {type: string, nullable: true}
        schedule: {$ref: "#/components/schemas/Schedule"}
    SessionSummary:
      type: object
      required: [id, map_id, policy, time, seq, robots, tasks, pending, on_time, late]
      properties:
        id: {type: string}
        map_id: {type: string}
        policy: {type: string}
        time: {type: number}
        seq: {type: integer}
        robots: {type: integer}
        tasks: {type: integer}
        pending: {type: integer, description: "Tasks no robot has been given yet (the forecast tells which no robot can serve)"}
        on_time: {type: integer, description: Tasks handed out whose predicted finish meets the deadline}
        late: {type: integer, description: Tasks handed out that will finish after their deadline}
    SessionMap:
      type: object
      required: [map_id, revision, width, height, rows, blocked_by_events]
      properties:
        map_id: {type: string}
        revision: {type: string}
        width: {type: integer}
        height: {type: integer}
        rows:
          type: array
          description: "One string per row, top to bottom: `.` free, `@` blocked"
          items: {type: string}
        blocked_by_events:
          type: array
          description: Cells this session's cells_changed events blocked and did not free since
          items: {$ref: "#/components/schemas/Cell"}
    Event:
      description: |
        What happened in the fleet. Every event carries the fleet's clock `time`; robots waiting
        with nothing to do that get work from an event are told at that time. A refused event
        changes nothing.
      oneOf:
        - {$ref: "#/components/schemas/IdleEvent"}
        - {$ref: "#/components/schemas/TaskAddedEvent"}
        - {$ref: "#/components/schemas/TaskCancelledEvent"}
        - {$ref: "#/components/schemas/RobotJoinedEvent"}
        - {$ref: "#/components/schemas/RobotLeftEvent"}
        - {$ref: "#/components/schemas/CapacityChangedEvent"}
        - {$ref: "#/components/schemas/TaskConstraintsChangedEvent"}
        - {$ref: "#/components/schemas/CellsChangedEvent"}
      discriminator: {propertyName: type}
    EventId:
      type: string
      minLength: 1
      maxLength: 200
      description: The client's id of the event, which makes it safe to retry
    IdleEvent:
      type: object
      description: "The robot is idle and asks for its next task. A report is a fact: the task it was on is done at `time`, early or late (its visit ends then, on time when by the deadline), and is never released, re-planned or handed out again, whatever happens after (robot_left, cells_changed); the robot stands at that task's cell, or at `cell` when it names another, from then on. Its next decision, its route, its forecast and the check of which robots a cells_changed cuts off all start from there (the session's robots[].from)"
      required: [type, robot, time]
      properties:
        type: {type: string, enum: [idle]}
        event_id: {$ref: "#/components/schemas/EventId"}
        robot: {type: string}
        time: {type: number, minimum: 0, maximum: 1.0e+12, description: "When the robot became idle: later than it was given its current task, or the report is stale (409 stale_event)"}
        cell:
          allOf: [{$ref: "#/components/schemas/Cell"}]
          description: "Where the robot is, when not where the session expects it (its task's cell, or where it waits): it is routed from here"
        finished: {type: string, description: "The task the robot finished (it is done at `time` either way); another than its current task makes the report stale (409 stale_event)"}
    TaskAddedEvent:
      type: object
      description: A new task joins the pending ones
      required: [type, time, task]
      properties:
        type: {type: string, enum: [task_added]}
        event_id: {$ref: "#/components/schemas/EventId"}
        time: {type: number, minimum: 0, maximum: 1.0e+12}
        task: {$ref: "#/components/schemas/Task"}
    TaskCancelledEvent:
      type: object
      description: A pending task is withdrawn (409 when it is already assigned)
      required: [type, time, task]
      properties:
        type: {type: string, enum: [task_cancelled]}
        event_id: {$ref: "#/components/schemas/EventId"}
        time: {type: number, minimum: 0, maximum: 1.0e+12}
        task: {type: string, description: The task id}
    RobotJoinedEvent:
      type: object
      description: "A robot joins idle at its cell, or one that left comes back (at a time not before it left, else 409), where it says; it gets a task at once, and is routed from that cell"
      required: [type, time, robot]
      properties:
        type: {type: string, enum: [robot_joined]}
        event_id: {$ref: "#/components/schemas/EventId"}
        time: {type: number, minimum: 0, maximum: 1.0e+12}
        robot: {$ref: "#/components/schemas/Robot"}
    RobotLeftEvent:
      type: object
      description: A robot leaves; a task it would finish after `time` goes back to pending
      required: [type, time, robot]
      properties:
        type: {type: string, enum: [robot_left]}
        event_id: {$ref: "#/components/schemas/EventId"}
        time: {type: number, minimum: 0, maximum: 1.0e+12}
        robot: {type: string}
    CapacityChangedEvent:
      type: object
      description: A robot's capacity per payload type changes; its current task keeps its times
      required: [type, time, robot, capacity]
      properties:
        type: {type: string, enum: [capacity_changed]}
        event_id: {$ref: "#/components/schemas/EventId"}
        time: {type: number, minimum: 0, maximum: 1.0e+12}
        robot: {type: string}
        capacity: {type: array, items: {type: number, minimum: 0, maximum: 1.0e+9}}
    TaskConstraintsChangedEvent:
      type: object
      description: "A pending task's constraints are set anew (409 when it is already assigned): robots (absent or null: any robot equipped for it) and priority (absent: 1) replace what the task had. Robots waiting with nothing to do may take it at once."
      required: [type, time, task]
      properties:
        type: {type: string, enum: [task_constraints_changed]}
        event_id: {$ref: "#/components/schemas/EventId"}
        time: {type: number, minimum: 0, maximum: 1.0e+12}
        task: {type: string, description: The task id}
        robots: {$ref: "#/components/schemas/AllowedRobots"}
        priority: {$ref: "#/components/schemas/Priority"}
    CellsChangedEvent:
      type: object
      description: |
        Cells of the session's map become blocked or free: the map gets a new revision (its
        content fingerprint), distance fields are recomputed, and every session on the map moves
        to it at its next event. Blocking a cell a robot of this session stands on or heads to is
        refused (409).
      required: [type, time]
      properties:
        type: {type: string, enum: [cells_changed]}
        event_id: {$ref: "#/components/schemas/EventId"}
        time: {type: number, minimum: 0, maximum: 1.0e+12}
        blocked: {type: array, items: {$ref: "#/components/schemas/Cell"}}
        freed: {type: array, items: {$ref: "#/components/schemas/Cell"}}
