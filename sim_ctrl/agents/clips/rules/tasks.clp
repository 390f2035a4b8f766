;;; tasks.clp - choose a task, claim it, expand it into steps and run them.
;;;
;;; A robot without a task proposes every order unit nobody of the team has
;;; claimed whose time has come and that it can still deliver (logical
;;; support: a proposal disappears when its conditions stop holding), takes
;;; the one worth most points per second and claims it over the team channel
;;; (an `outbox` fact the glue sends). The glue answers with `granted` or
;;; `lost` after the teammates had a step to object. A granted task expands
;;; into steps (a product's machine visits, docs/rules.md); the lowest
;;; pending step becomes an `execute` fact, which the glue runs as a sequence
;;; of skills and prepares and answers with a `step-result`.

(deftemplate proposal
  (slot order (type INTEGER))
  (slot unit (type INTEGER))
  (slot rate (type NUMBER)))

(deftemplate task
  (slot id (type INTEGER))
  (slot order (type INTEGER))
  (slot unit (type INTEGER))
  (slot resource (type STRING))
  (slot state (type SYMBOL) (allowed-symbols CLAIMING ACTIVE DONE FAILED)))

(deftemplate step
  (slot task (type INTEGER))
  (slot seq (type INTEGER))
  (slot action (type SYMBOL))       ; buffer-cap get-base feed ring pickup mount-cap deliver
  (slot machine (type STRING) (default ""))
  (slot param (default ""))         ; a base colour, ring colour or gate
  (slot count (type INTEGER) (default 0))
  (slot state (type SYMBOL) (allowed-symbols PENDING RUNNING DONE FAILED) (default PENDING))
  (slot tries (type INTEGER) (default 0))
  (slot not-before (type NUMBER) (default 0.0)))

;;; To the glue: run this step now.
(deftemplate execute
  (slot task (type INTEGER))
  (slot seq (type INTEGER))
  (slot action (type SYMBOL))
  (slot machine (type STRING))
  (slot param)
  (slot count (type INTEGER)))

;;; From the glue: how the executed step ended.
(deftemplate step-result
  (slot task (type INTEGER))
  (slot seq (type INTEGER))
  (slot ok (type SYMBOL) (allowed-symbols TRUE FALSE))
  (slot reason (type STRING) (default "")))

;;; To the glue: claim or release a resource on the team channel.
(deftemplate outbox
  (slot kind (type SYMBOL) (allowed-symbols claim release))
  (slot resource (type STRING)))

;;; From the glue: the outcome of our claim.
(deftemplate granted (slot resource (type STRING)))
(deftemplate lost (slot resource (type STRING)))

;;; To the glue: drop or use what the gripper holds (no task needs it).
(deftemplate dispose)
;;; To the glue: drive into the field.
(deftemplate enter)

;;; To the glue: buffer a cap at a cap station for whichever product needs it next.
(deftemplate stock (slot machine (type STRING)))
;;; To the glue: bring one base onto a ring station's slide (+2 points, and a ring
;;; that costs bases is paid from it later).
(deftemplate fill (slot machine (type STRING)))

;;; An order unit we abandoned: not chosen again until then.
(deftemplate cooldown (slot resource (type STRING)) (slot until (type NUMBER)))

;;; An order unit whose product is in the DS: claimed until the delivery counts.
(deftemplate linger (slot resource (type STRING)))

;;; To the glue: take our abandoned piece off a machine's output.
(deftemplate clear (slot machine (type STRING)))
;;; To the glue: feed a spare base into a machine our dropped put left PREPARED
;;; (a DS or RS cannot be unprepared; nobody could use it otherwise).
(deftemplate flush (slot machine (type STRING)))

(defglobal ?*task-id* = 0)

(deffunction unit-resource (?order ?unit)
  (str-cat "order-" ?order "-" ?unit))

(deffunction ring-station-for (?color)
  (do-for-fact ((?rs ring-station)) (member$ ?color ?rs:colors)
    (return ?rs:name))
  (return ""))

(deffunction cap-station-for (?color)
  (do-for-fact ((?cs cap-station)) (eq ?cs:color ?color)
    (return ?cs:name))
  (return ""))

(deffunction bases-for (?color)
  (do-for-fact ((?c ring-cost)) (eq ?c:color ?color)
    (return ?c:bases))
  (return -1))

;;; The ring colours of order ?id (world.clp's order-rings).
(deffunction rings-of (?id)
  (do-for-fact ((?r order-rings)) (eq ?r:order ?id)
    (return ?r:rings))
  (return (create$)))

;;; Whether every ring of the order has a station and a known cost.
(deffunction rings-known ($?rings)
  (foreach ?color ?rings
    (if (or (eq (ring-station-for ?color) "") (< (bases-for ?color) 0)) then (return FALSE)))
  (return TRUE))

;;; Seconds from taking an order to its product in the DS: a C0 whose cap station
;;; has a cap stocked skips buffering one.
(deffunction expected (?estimate ?cap-part ?cap $?rings)
  (if (and (= (length$ ?rings) 0)
           (any-factp ((?b cap-buffered)) (eq ?b:station (cap-station-for ?cap))))
   then (return (- ?estimate ?cap-part)))
  (return ?estimate))

(deffunction held-by-teammate (?resource)
  (do-for-fact ((?me me)) TRUE
    (return (any-factp ((?c claim)) (and (eq ?c:resource ?resource) (neq ?c:robot ?me:number)))))
  (return FALSE))

(deffunction usable (?machine ?now)
  (if (any-factp ((?a avoid)) (and (eq ?a:machine ?machine) (> ?a:until ?now)))
   then (return FALSE))
  (do-for-fact ((?m machine)) (eq ?m:name ?machine)
    (return (not (member$ ?m:state (create$ "BROKEN" "DOWN")))))
  (return FALSE))

;;; ---- starting -------------------------------------------------------------
(defrule enter-field
  (me (in-field FALSE))
  (not (enter))
  (not (execute))
  =>
  (assert (enter)))

(defrule clear-an-abandoned-piece
  (me (in-field TRUE) (holding FALSE) (piece-at ?m&~""))
  (not (task (state CLAIMING|ACTIVE)))
  (not (execute))
  (not (clear))
  =>
  (assert (clear (machine ?m))))

(defrule flush-what-we-left-prepared
  (me (in-field TRUE) (holding FALSE) (left-prepared ?m&~""))
  (not (task (state CLAIMING|ACTIVE)))
  (not (execute))
  (not (flush))
  =>
  (assert (flush (machine ?m))))

(defrule dispose-what-nobody-needs
  (me (in-field TRUE) (holding TRUE))
  (not (task (state CLAIMING|ACTIVE)))
  (not (execute))
  (not (dispose))
  =>
  (assert (dispose)))

;;; ---- stocking, when no order can be started ---------------------------------
;;; A robot with nothing to start supplies what products need: a cap buffered
;;; at a cap station nobody uses (the next product there skips its buffer-cap
;;; step), then bases onto slides with room. The choices come after every
;;; proposal (lower salience) and only while none is made; a teammate's claim on
;;; the machine keeps us away (the glue tries the claim once, never waits in line).
(defrule stock-a-cap
  (declare (salience -5))
  (me (in-field TRUE) (holding FALSE) (piece-at "") (left-prepared ""))
  (not (task (state CLAIMING|ACTIVE)))
  (not (proposal))
  (not (execute))
  (not (stock))
  (not (fill))
  (game (time ?now) (end ?end&:(< ?now (- ?end 60.0))))
  (cap-station (name ?cs))
  (not (cap-buffered (station ?cs)))
  (not (claim (resource ?cs)))
  (test (usable ?cs ?now))
  =>
  (assert (stock (machine ?cs))))

(defrule fill-a-slide
  (declare (salience -6))
  (me (in-field TRUE) (holding FALSE) (piece-at "") (left-prepared ""))
  (not (task (state CLAIMING|ACTIVE)))
  (not (proposal))
  (not (execute))
  (not (stock))
  (not (fill))
  (game (time ?now) (end ?end&:(< ?now (- ?end 30.0))))
  (settings (max-slide ?max))
  (slide (station ?rs) (bases ?n&:(< ?n ?max)))
  (not (slide (station ?other&~?rs) (bases ?m&:(< ?m ?n))))  ; the emptiest slide
  (not (claim (resource =(str-cat ?rs "-fill"))))
  (test (usable ?rs ?now))
  =>
  (assert (fill (machine ?rs))))

;;; ---- choosing -------------------------------------------------------------
(defrule propose-order-unit
  (logical
    (me (in-field TRUE) (holding FALSE) (piece-at "") (left-prepared ""))
    (not (task (state CLAIMING|ACTIVE)))
    (game (time ?now) (end ?game-end))
    (settings (start-margin ?margin) (ds-time ?ds))
    (order (id ?id) (begin ?begin) (end ?end) (cap ?cap)
           (points ?points) (estimate ?full) (cap-part ?cap-part))
    (order-rings (order ?id) (rings $?rings))
    (order-unit (order ?id) (unit ?unit))
    (not (claim (resource =(unit-resource ?id ?unit))))
    (not (cooldown (resource =(unit-resource ?id ?unit))))
    (test (>= (+ ?now (expected ?full ?cap-part ?cap ?rings) ?margin) ?begin)) ; its time has come
    (test (<= (+ ?now (expected ?full ?cap-part ?cap ?rings) ?ds) ?game-end)) ; registers in time
    (test (neq (cap-station-for ?cap) ""))
    (test (rings-known ?rings)))
  (test (usable (cap-station-for ?cap) ?now))
  ;; a C0 goes straight to its cap station: not while a teammate works there
  ;; (waiting in line would idle this robot; another order or a chore is better)
  (test (or (> (length$ ?rings) 0) (not (held-by-teammate (cap-station-for ?cap)))))
  =>
  (bind ?est (expected ?full ?cap-part ?cap ?rings))
  (bind ?finish (max (+ ?now ?est) ?begin))
  (bind ?pay (if (<= (+ ?now ?est) ?end) then ?points else (- ?points 15)))
  (assert (proposal (order ?id) (unit ?unit) (rate (/ ?pay (max 1.0 (- ?finish ?now)))))))

(defrule choose-best-proposal
  (me (number ?me))
  (game (time ?now))
  (proposal (order ?id) (unit ?unit) (rate ?rate))
  (not (proposal (rate ?other&:(> ?other ?rate))))
  (not (task (state CLAIMING|ACTIVE)))
  =>
  (bind ?*task-id* (+ ?*task-id* 1))
  (bind ?resource (unit-resource ?id ?unit))
  (assert (task (id ?*task-id*) (order ?id) (unit ?unit) (resource ?resource) (state CLAIMING)))
  (assert (outbox (kind claim) (resource ?resource))))

(defrule claim-granted
  ?t <- (task (id ?task) (order ?id) (resource ?r) (state CLAIMING))
  ?g <- (granted (resource ?r))
  (order (id ?id) (complexity ?c) (base ?base) (cap ?cap) (gate ?gate))
  (order-rings (order ?id) (rings $?rings))
  =>
  (retract ?g)
  (modify ?t (state ACTIVE))
  (bind ?cs (cap-station-for ?cap))
  ;; bases each ring station needs for this product, fed before the base is taken
  (bind ?stations (create$))
  (foreach ?color ?rings
    (bind ?rs (ring-station-for ?color))
    (if (not (member$ ?rs ?stations)) then (bind ?stations (create$ ?stations ?rs))))
  (bind ?seq 10)
  (foreach ?rs ?stations
    (bind ?need 0)
    (foreach ?color ?rings
      (if (eq (ring-station-for ?color) ?rs) then (bind ?need (+ ?need (bases-for ?color)))))
    (if (> ?need 0) then
      (assert (step (task ?task) (seq ?seq) (action feed) (machine ?rs) (count ?need)))
      (bind ?seq (+ ?seq 1))))
  (if (= (length$ ?rings) 0) then
    ;; C0: the cap first, then the base straight to the cap station
    (assert (step (task ?task) (seq 50) (action buffer-cap) (machine ?cs))))
  (assert (step (task ?task) (seq 100) (action get-base) (param ?base)))
  (bind ?i 0)
  (foreach ?color ?rings
    (bind ?i (+ ?i 1))
    (bind ?rs (ring-station-for ?color))
    (assert (step (task ?task) (seq (+ 100 (* 20 ?i))) (action ring) (machine ?rs)
                  (param ?color) (count (bases-for ?color))))
    (if (= ?i (length$ ?rings)) then
      ;; while the last ring is mounted, buffer the cap
      (assert (step (task ?task) (seq (+ 105 (* 20 ?i))) (action buffer-cap) (machine ?cs))))
    (assert (step (task ?task) (seq (+ 110 (* 20 ?i))) (action pickup) (machine ?rs))))
  (assert (step (task ?task) (seq 900) (action mount-cap) (machine ?cs)))
  (assert (step (task ?task) (seq 950) (action deliver) (param ?gate))))

(defrule claim-lost
  ?t <- (task (resource ?r) (state CLAIMING))
  ?l <- (lost (resource ?r))
  =>
  (retract ?l ?t))

;;; ---- running --------------------------------------------------------------
(defrule run-next-step
  (task (id ?task) (state ACTIVE))
  (game (time ?now))
  ?s <- (step (task ?task) (seq ?seq) (state PENDING) (action ?a) (machine ?m)
              (param ?p) (count ?n) (not-before ?nb&:(>= ?now ?nb)))
  (not (step (task ?task) (state PENDING) (seq ?other&:(< ?other ?seq))))
  (not (step (task ?task) (state RUNNING)))
  (not (execute))
  =>
  (modify ?s (state RUNNING))
  (assert (execute (task ?task) (seq ?seq) (action ?a) (machine ?m) (param ?p) (count ?n))))

(defrule step-succeeded
  ?r <- (step-result (task ?task) (seq ?seq) (ok TRUE))
  ?s <- (step (task ?task) (seq ?seq) (state RUNNING))
  =>
  (retract ?r)
  (modify ?s (state DONE)))

(defrule task-done
  ?t <- (task (id ?task) (resource ?r) (state ACTIVE))
  (not (step (task ?task) (state PENDING|RUNNING|FAILED)))
  =>
  (modify ?t (state DONE))
  ;; the claim stays until the delivery registers (the unit's fact goes away)
  (assert (linger (resource ?r))))

(defrule release-when-delivered
  ?l <- (linger (resource ?r))
  (task (resource ?r) (order ?id) (unit ?unit))
  (not (order-unit (order ?id) (unit ?unit)))
  =>
  (retract ?l)
  (assert (outbox (kind release) (resource ?r))))

(defrule forget-finished-tasks
  (declare (salience -10))
  ?t <- (task (id ?task) (resource ?r) (state DONE|FAILED))
  (not (linger (resource ?r)))
  =>
  (do-for-all-facts ((?s step)) (eq ?s:task ?task) (retract ?s))
  (retract ?t))

;;; ---- for the glue -----------------------------------------------------------
;;; The next game time after ?now at which a time condition of these rules can
;;; change while nothing else does: an order's time comes, a cooldown or an
;;; avoidance ends, a step's retry pause is over (1.0e9: none). A robot with
;;; nothing to do sleeps until then or news (robot.py, sleep_until).
(deffunction next-wake (?now)
  (bind ?wake 1.0e9)
  (do-for-all-facts ((?c cooldown)) (>= ?c:until ?now) (bind ?wake (min ?wake ?c:until)))
  (do-for-all-facts ((?a avoid)) (>= ?a:until ?now) (bind ?wake (min ?wake ?a:until)))
  (do-for-all-facts ((?s step)) (and (eq ?s:state PENDING) (>= ?s:not-before ?now))
    (bind ?wake (min ?wake ?s:not-before)))
  (bind ?margin 0.0)
  (do-for-fact ((?set settings)) TRUE (bind ?margin ?set:start-margin))
  (do-for-all-facts ((?o order)) TRUE
    (bind ?due (- ?o:begin (expected ?o:estimate ?o:cap-part ?o:cap (rings-of ?o:id)) ?margin))
    (if (> ?due ?now) then (bind ?wake (min ?wake ?due))))
  (return ?wake))

;;; Everything the glue acts on after a run, in one call: claims to send, the
;;; step or chore to run, and whether a task is under way.
(deffunction decisions ()
  (create$ (find-all-facts ((?f outbox)) TRUE)
           (find-all-facts ((?f execute)) TRUE)
           (find-all-facts ((?f enter)) TRUE)
           (find-all-facts ((?f dispose)) TRUE)
           (find-all-facts ((?f clear)) TRUE)
           (find-all-facts ((?f flush)) TRUE)
           (find-all-facts ((?f stock)) TRUE)
           (find-all-facts ((?f fill)) TRUE)
           (find-all-facts ((?f task)) (member$ ?f:state (create$ CLAIMING ACTIVE)))))
