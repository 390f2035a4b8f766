// sim_ctrl game viewer: draws one RCLL game report (embedded in the page as JSON)
// on an SVG field: zones, navgraph, machines coloured by state, robots moving
// along their driven paths with what they carry, the orders board, the score
// and every point entry; play / pause / speed / time slider / next point.
// Reads only the report (and the field geometry the page embeds). The state
// shown is mirrored in data attributes (#app[data-game-time], .robot[data-x],
// #score-cyan[data-score] ...) for the browser tests.
"use strict";
(function () {
  const SVG = "http://www.w3.org/2000/svg";
  const STATE_COLOURS = {
    IDLE: "#b0b0b0", BROKEN: "#e53935", PREPARED: "#fdd835", PROCESSING: "#43a047",
    PROCESSED: "#7cb342", "READY-AT-OUTPUT": "#1e88e5", "WAIT-IDLE": "#8d6e63",
    DOWN: "#37474f", OFFLINE: "#616161",
  };
  const TEAM_COLOURS = { CYAN: "#00acc1", MAGENTA: "#c2185b" };
  const PART_COLOURS = {
    BASE_RED: "#e53935", BASE_BLACK: "#212121", BASE_SILVER: "#c0c0c0", BASE_CLEAR: "#f5f5f5",
    RING_BLUE: "#1e88e5", RING_GREEN: "#43a047", RING_ORANGE: "#fb8c00", RING_YELLOW: "#fdd835",
    CAP_BLACK: "#212121", CAP_GREY: "#9e9e9e",
  };
  const MACHINE_W = 0.7, MACHINE_D = 0.35, ROBOT_R = 0.2;

  function el(name, attrs, parent) {
    const node = document.createElementNS(SVG, name);
    for (const k in attrs) node.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(node);
    return node;
  }
  function html(name, attrs, parent, text) {
    const node = document.createElement(name);
    for (const k in attrs) node.setAttribute(k, attrs[k]);
    if (text !== undefined) node.textContent = text;
    if (parent) parent.appendChild(node);
    return node;
  }
  function clock(t) {
    const s = Math.max(0, t);
    const m = Math.floor(s / 60);
    const rest = s - 60 * m;
    return String(m).padStart(2, "0") + ":" + rest.toFixed(1).padStart(4, "0");
  }
  // last index i with list[i].t <= t, or -1
  function lastAt(list, t) {
    let lo = 0, hi = list.length - 1, found = -1;
    while (lo <= hi) {
      const mid = (lo + hi) >> 1;
      if (list[mid].t <= t) { found = mid; lo = mid + 1; } else { hi = mid - 1; }
    }
    return found;
  }

  // ---- the model: timelines computed from the report ---------------------------------
  // (the live page grows its report as the refbox tells and builds the model again)
  function pushInOrder(list, item) {
    list.push(item);
    if (list.length > 1 && list[list.length - 2].t > item.t) list.sort(function (a, b) { return a.t - b.t; });
  }
  function addEvents(model, events) {
    const byRobot = model.byRobot, byMachine = model.byMachine, nodes = model.nodes;
    for (const e of events) {
      if (e.type === "drive" && byRobot[e.robot]) {
        const pts = e.path.map(function (p) { return nodes[p]; }).filter(Boolean);
        if (!pts.length) continue;
        const cum = [0];
        for (let i = 1; i < pts.length; i++) {
          cum.push(cum[i - 1] + Math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]));
        }
        pushInOrder(byRobot[e.robot].drives, { t: e.t, duration: e.duration, pts: pts, cum: cum });
      } else if (e.type === "machine_state" && byMachine[e.machine]) {
        pushInOrder(byMachine[e.machine].states, { t: e.t, state: e.state });
      } else if (e.type === "skill" && byRobot[e.robot] && e.status === "FINAL") {
        const name = e.skill.split("{")[0];
        const place = (/place="([^"]*)"/.exec(e.skill) || [])[1] || "";
        const where = (/(side|shelf)="?([A-Za-z]+)/.exec(e.skill) || [])[2] || "";
        if (name === "get_product_from") pushInOrder(byRobot[e.robot].carry, { t: e.t, what: "from " + place + (where ? " " + where.toLowerCase() : "") });
        else if (name === "bring_product_to") pushInOrder(byRobot[e.robot].carry, { t: e.t, what: "" });
      } else if (e.type === "workpiece_lost") {
        const who = (/by ([CM]-R\d)/.exec(e.reason || "") || [])[1];
        if (who && byRobot[who]) pushInOrder(byRobot[who].carry, { t: e.t, what: "" });
      }
    }
  }
  function buildModel(report, field) {
    const nodes = {};
    for (const n of report.navgraph.nodes) nodes[n.name] = [n.x, n.y];
    const robots = report.robots.map(function (r) {
      const start = nodes[r.name.slice(0, 1) + "-ins-" + r.number];
      return { name: r.name, team: r.team, number: r.number, drives: [], carry: [], start: start || null };
    });
    const byRobot = {};
    for (const r of robots) byRobot[r.name] = r;
    const machines = report.machines.map(function (m) {
      return { name: m.name, team: m.team, type: m.type, zone: m.zone, pose: m.pose, states: [{ t: 0, state: "IDLE" }] };
    });
    const byMachine = {};
    for (const m of machines) byMachine[m.name] = m;
    const model = { report: report, field: field, nodes: nodes, robots: robots, machines: machines, byRobot: byRobot, byMachine: byMachine };
    addEvents(model, report.events);
    const points = report.points.map(function (p) {
      return { t: p["game-time"], team: p.team, points: p.points, reason: p.reason };
    }).sort(function (a, b) { return a.t - b.t; });
    let cyan = 0, magenta = 0;
    for (const p of points) {
      if (p.team === "CYAN") cyan += p.points; else magenta += p.points;
      p.cyan = cyan; p.magenta = magenta;
    }
    const deliveries = report.deliveries.map(function (d) {
      return { t: d["game-time"], team: d.team, order: d.order, outcome: d.outcome, points: d.points };
    }).sort(function (a, b) { return a.t - b.t; });
    model.points = points;
    model.deliveries = deliveries;
    model.end = report["game-time-end"] || 900;
    return model;
  }

  function robotAt(robot, t) {
    const i = lastAt(robot.drives, t);
    if (i < 0) return robot.start || (robot.drives.length ? robot.drives[0].pts[0] : [0, -0.5]);
    const d = robot.drives[i];
    const total = d.cum[d.cum.length - 1];
    if (t >= d.t + d.duration || total === 0 || d.duration <= 0) return d.pts[d.pts.length - 1];
    const along = total * (t - d.t) / d.duration;
    for (let k = 1; k < d.pts.length; k++) {
      if (d.cum[k] >= along) {
        const seg = d.cum[k] - d.cum[k - 1];
        const f = seg > 0 ? (along - d.cum[k - 1]) / seg : 1;
        return [d.pts[k - 1][0] + f * (d.pts[k][0] - d.pts[k - 1][0]),
                d.pts[k - 1][1] + f * (d.pts[k][1] - d.pts[k - 1][1])];
      }
    }
    return d.pts[d.pts.length - 1];
  }
  function carryingAt(robot, t) {
    const i = lastAt(robot.carry, t);
    return i < 0 ? "" : robot.carry[i].what;
  }
  function stateAt(machine, t) {
    return machine.states[lastAt(machine.states, t)].state;
  }
  function scoreAt(model, t) {
    const i = lastAt(model.points, t);
    return i < 0 ? [0, 0] : [model.points[i].cyan, model.points[i].magenta];
  }

  // ---- drawing ----------------------------------------------------------------------
  function drawField(model, svg) {
    const f = model.field;
    let xmin = f.x_min, xmax = f.x_max, ymin = f.y_min, ymax = f.y_max;
    for (const name in model.nodes) {
      const p = model.nodes[name];
      xmin = Math.min(xmin, p[0]); xmax = Math.max(xmax, p[0]);
      ymin = Math.min(ymin, p[1]); ymax = Math.max(ymax, p[1]);
    }
    const pad = 0.4;
    svg.setAttribute("viewBox", [xmin - pad, -(ymax + pad), xmax - xmin + 2 * pad, ymax - ymin + 2 * pad].join(" "));
    el("rect", { x: f.x_min, y: -f.y_max, width: f.x_max - f.x_min, height: f.y_max - f.y_min, class: "arena" }, svg);
    const zones = el("g", { class: "zones" }, svg);
    for (const z of f.zones) {
      el("rect", { x: z.rect[0], y: -z.rect[3], width: z.rect[2] - z.rect[0], height: z.rect[3] - z.rect[1], class: "zone zone-" + z.team.toLowerCase() }, zones);
      const label = el("text", { x: z.rect[0] + 0.08, y: -z.rect[3] + 0.22, class: "zone-label" }, zones);
      label.textContent = z.name;
    }
    const graph = el("g", { class: "navgraph" }, svg);
    for (const edge of model.report.navgraph.edges) {
      const a = model.nodes[edge[0]], b = model.nodes[edge[1]];
      if (a && b) el("line", { x1: a[0], y1: -a[1], x2: b[0], y2: -b[1], class: "edge" }, graph);
    }
    for (const name in model.nodes) {
      const p = model.nodes[name];
      el("circle", { cx: p[0], cy: -p[1], r: 0.035, class: "node" }, graph);
    }
    const machines = el("g", { class: "machines" }, svg);
    for (const m of model.machines) {
      const deg = -m.pose[2] * 180 / Math.PI;
      const g = el("g", { class: "machine", "data-machine": m.name, transform: "translate(" + m.pose[0] + "," + (-m.pose[1]) + ")" }, machines);
      m.body = el("rect", { x: -MACHINE_D / 2, y: -MACHINE_W / 2, width: MACHINE_D, height: MACHINE_W, transform: "rotate(" + deg + ")", class: "machine-body", stroke: TEAM_COLOURS[m.team] }, g);
      // the output side (yaw direction) gets a small mark
      el("rect", { x: MACHINE_D / 2 - 0.06, y: -MACHINE_W / 2, width: 0.06, height: MACHINE_W, transform: "rotate(" + deg + ")", class: "machine-output" }, g);
      const label = el("text", { x: 0, y: 0.55, class: "machine-label" }, g);
      label.textContent = m.name;
      m.g = g;
    }
    const robots = el("g", { class: "robots" }, svg);
    for (const r of model.robots) {
      const g = el("g", { class: "robot", "data-robot": r.name }, robots);
      el("circle", { r: ROBOT_R, fill: TEAM_COLOURS[r.team], class: "robot-body" }, g);
      r.load = el("rect", { x: -0.07, y: -0.07, width: 0.14, height: 0.14, class: "robot-load" }, g);
      const label = el("text", { x: 0, y: -0.24, class: "robot-label" }, g);
      label.textContent = r.name;
      r.g = g;
    }
  }

  function productChips(order, parent) {
    const chips = html("span", { class: "product" }, parent);
    html("span", { class: "chip base", style: "background:" + PART_COLOURS[order["base-color"]], title: order["base-color"] }, chips);
    for (const ring of order["ring-colors"]) html("span", { class: "chip ring", style: "background:" + PART_COLOURS[ring], title: ring }, chips);
    html("span", { class: "chip cap", style: "background:" + PART_COLOURS[order["cap-color"]], title: order["cap-color"] }, chips);
  }

  function buildOrders(model, table) {
    const head = html("tr", {}, html("thead", {}, table));
    for (const h of ["#", "C", "product", "qty", "window", "gate", "cyan", "magenta"]) html("th", {}, head, h);
    const body = html("tbody", {}, table);
    model.orderRows = model.report.orders.map(function (o) {
      const tr = html("tr", { class: "order", "data-order": o.id }, body);
      html("td", {}, tr, String(o.id));
      html("td", {}, tr, o.complexity);
      productChips(o, html("td", {}, tr));
      html("td", {}, tr, String(o["quantity-requested"]));
      html("td", {}, tr, clock(o["delivery-period"][0]).slice(0, 5) + "–" + clock(o["delivery-period"][1]).slice(0, 5));
      html("td", {}, tr, String(o["delivery-gate"]));
      return { order: o, tr: tr, cyan: html("td", { class: "del-cyan" }, tr), magenta: html("td", { class: "del-magenta" }, tr) };
    });
  }

  function drawTimeline(model, svg) {
    const W = 1000, H = 120, top = Math.max(10, model.points.length ? Math.max.apply(null, model.points.map(function (p) { return Math.max(p.cyan, p.magenta); })) : 10);
    const bottom = Math.min(0, model.points.length ? Math.min.apply(null, model.points.map(function (p) { return Math.min(p.cyan, p.magenta); })) : 0);
    svg.setAttribute("viewBox", "0 0 " + W + " " + H);
    svg.setAttribute("preserveAspectRatio", "none");
    const x = function (t) { return W * t / model.end; };
    const y = function (v) { return H - 8 - (H - 16) * (v - bottom) / (top - bottom || 1); };
    for (const team of ["CYAN", "MAGENTA"]) {
      let d = "M0," + y(0), last = 0;
      for (const p of model.points) {
        const v = team === "CYAN" ? p.cyan : p.magenta;
        d += " L" + x(p.t) + "," + y(last) + " L" + x(p.t) + "," + y(v);
        last = v;
      }
      d += " L" + W + "," + y(last);
      el("path", { d: d, class: "score-line", stroke: TEAM_COLOURS[team] }, svg);
    }
    for (const p of model.points) {
      const py = y(p.team === "CYAN" ? p.cyan : p.magenta);
      el("line", { x1: x(p.t), x2: x(p.t), y1: py - 4, y2: py + 4, stroke: TEAM_COLOURS[p.team], class: "point-mark" }, svg);
    }
    model.cursor = el("line", { x1: 0, x2: 0, y1: 0, y2: H, class: "cursor" }, svg);
    model.timelineX = x;
  }

  // ---- the page -----------------------------------------------------------------------
  function start() {
    const app = document.getElementById("app");
    const report = JSON.parse(document.getElementById("report").textContent);
    const field = JSON.parse(document.getElementById("field").textContent);
    const slider = document.getElementById("slider");
    const log = document.getElementById("points-log");
    const play = document.getElementById("play");
    const speed = document.getElementById("speed");
    let model = null, now = 0, playing = false, lastFrame = 0, shownPoints = -1;

    // (re)draw everything from the report: once for a replay, on news when live
    function build() {
      model = buildModel(report, field);
      const teams = report.teams;
      document.getElementById("team-cyan").textContent = teams[0] || "—";
      document.getElementById("team-magenta").textContent = teams[1] || "—";
      document.getElementById("seed").textContent = typeof report.seed === "number" ? "seed " + report.seed : "";
      const svg = document.getElementById("field-svg"), orders = document.getElementById("orders");
      const timeline = document.getElementById("timeline");
      svg.textContent = ""; orders.textContent = ""; timeline.textContent = "";
      drawField(model, svg);
      buildOrders(model, orders);
      drawTimeline(model, timeline);
      slider.max = String(model.end);
      shownPoints = -2;
    }

    function render(t) {
      now = Math.max(0, Math.min(model.end, t));
      app.dataset.gameTime = now.toFixed(3);
      slider.value = String(now);
      document.getElementById("clock").textContent = clock(now);
      const score = scoreAt(model, now);
      const sc = document.getElementById("score-cyan"), sm = document.getElementById("score-magenta");
      sc.textContent = String(score[0]); sc.dataset.score = String(score[0]);
      sm.textContent = String(score[1]); sm.dataset.score = String(score[1]);
      for (const m of model.machines) {
        const state = stateAt(m, now);
        if (m.g.dataset.state !== state) {
          m.g.dataset.state = state;
          m.body.setAttribute("fill", STATE_COLOURS[state] || "#ffffff");
          m.g.setAttribute("data-title", m.name + ": " + state);
        }
      }
      for (const r of model.robots) {
        const p = robotAt(r, now);
        r.g.setAttribute("transform", "translate(" + p[0] + "," + (-p[1]) + ")");
        r.g.dataset.x = p[0].toFixed(3);
        r.g.dataset.y = p[1].toFixed(3);
        const load = carryingAt(r, now);
        r.g.dataset.carrying = load;
        r.load.style.display = load ? "" : "none";
      }
      for (const row of model.orderRows) {
        const o = row.order;
        const counts = { CYAN: 0, MAGENTA: 0 };
        for (const d of model.deliveries) {
          if (d.t > now) break;
          if (d.order === o.id && (d.outcome === "in-window" || d.outcome === "late")) counts[d.team] += 1;
        }
        row.cyan.textContent = String(counts.CYAN);
        row.magenta.textContent = String(counts.MAGENTA);
        const active = o["activate-at"] <= now;
        const open = active && o["delivery-period"][0] <= now && now <= o["delivery-period"][1];
        row.tr.className = "order " + (!active ? "future" : open ? "open" : now > o["delivery-period"][1] ? "over" : "waiting");
      }
      const upto = lastAt(model.points, now);
      if (upto !== shownPoints) {
        shownPoints = upto;
        log.textContent = "";
        for (let i = upto; i >= 0 && i > upto - 60; i--) {
          const p = model.points[i];
          const li = html("li", { class: "entry entry-" + p.team.toLowerCase() }, log);
          html("span", { class: "entry-time" }, li, clock(p.t));
          html("span", { class: "entry-points" }, li, (p.points > 0 ? "+" : "") + p.points);
          html("span", { class: "entry-reason" }, li, p.reason);
        }
        document.getElementById("entries").textContent = String(upto + 1) + " / " + model.points.length;
      }
      model.cursor.setAttribute("x1", model.timelineX(now));
      model.cursor.setAttribute("x2", model.timelineX(now));
    }

    function frame(stamp) {
      if (!playing) return;
      const dt = lastFrame ? (stamp - lastFrame) / 1000 : 0;
      lastFrame = stamp;
      render(now + dt * Number(speed.value));
      if (now >= model.end) { setPlaying(false); return; }
      requestAnimationFrame(frame);
    }
    function setPlaying(on) {
      playing = on;
      app.dataset.playing = on ? "true" : "false";
      play.textContent = on ? "Pause" : "Play";
      if (on) {
        if (now >= model.end) render(0);
        lastFrame = 0;
        requestAnimationFrame(frame);
      }
    }
    play.addEventListener("click", function () { setPlaying(!playing); });
    slider.addEventListener("input", function () { render(Number(slider.value)); });
    document.getElementById("next-point").addEventListener("click", function () {
      const next = model.points.find(function (p) { return p.t > now + 1e-9; });
      if (next) render(next.t);
    });
    document.getElementById("timeline").addEventListener("click", function (event) {
      const box = event.currentTarget.getBoundingClientRect();
      render(model.end * (event.clientX - box.left) / box.width);
    });
    document.addEventListener("keydown", function (event) {
      if (event.target.tagName === "INPUT" || event.target.tagName === "SELECT") return;
      if (event.key === " ") { event.preventDefault(); setPlaying(!playing); }
      else if (event.key === "ArrowRight") render(now + 10);
      else if (event.key === "ArrowLeft") render(now - 10);
    });
    build();
    window.simCtrlViewer = { render: render, model: function () { return model; }, robotAt: robotAt, setPlaying: setPlaying };
    if (app.dataset.mode === "live") startLive(app, report, build, render);
    const hash = /t=([\d.]+)/.exec(location.hash);
    render(hash ? Number(hash[1]) : 0);
    app.dataset.firstFrameMs = performance.now().toFixed(1);  // since navigation start
    app.dataset.ready = "true";
  }

  // ---- live mode: poll the local relay (sim-ctrl view --live) ---------------------------
  // The relay passes on what the refbox tells a following controller: game_state and
  // points, game_setup (navgraph, machines, robots) and game_events (entries of the
  // report's event log, activated orders). They are added to the page's report, which is
  // drawn by the replay's renderer; between polls the clock runs on at the game's pace.
  function startLive(app, report, build, render) {
    const status = document.getElementById("live-status");
    let next = 0, clockNow = 0, clockAt = 0, rate = 0, phase = "", stateTime = 0;
    status.textContent = "live: waiting for the game";
    function apply(u) {
      if (u.kind === "setup") {
        report.teams = u.teams; report.navgraph = u.navgraph; report.machines = u.machines;
        report.robots = u.robots; report["game-time-end"] = u["production-end"] || report["game-time-end"];
        return true;
      }
      if (u.kind === "events") {
        for (const o of u.orders) if (!report.orders.some(function (x) { return x.id === o.id; })) report.orders.push(o);
        report.orders.sort(function (a, b) { return a.id - b.id; });
        for (const e of u.events) {
          report.events.push(e);
          if (e.type === "delivery") report.deliveries.push({ "game-time": e.t, team: e.team, order: e.order, outcome: e.outcome, points: e.points });
        }
        return true;
      }
      if (u.kind === "points") {
        report.points.push({ "game-time": u["game-time"], team: u.team, points: u.points, reason: u.reason });
        return true;
      }
      if (u.kind === "state") {
        stateTime = u.game_time;
        phase = u.phase;
        status.textContent = "live: " + u.phase.toLowerCase() + (u.overtime ? " (overtime)" : "");
        if (stateTime > report["game-time-end"]) { report["game-time-end"] = stateTime; return true; }
      }
      return false;
    }
    // the game's pace (game seconds per wall second), from the clocks of two polls
    function clockSeen() {
      const wall = performance.now();
      if (stateTime > clockNow) {
        rate = clockAt ? (stateTime - clockNow) / Math.max(0.001, (wall - clockAt) / 1000) : 0;
        clockNow = stateTime; clockAt = wall;
      } else if (!clockAt) clockAt = wall;
    }
    // the clock between two game_states: on at the pace seen so far, at most one game second
    function liveTime() {
      if (phase !== "PRODUCTION" || !rate) return clockNow;
      return clockNow + Math.min(1, rate * (performance.now() - clockAt) / 1000);
    }
    let over = false;
    function tick() {
      if (over) return;
      render(liveTime());
      requestAnimationFrame(tick);
    }
    function poll() {
      fetch("/updates?since=" + next, { cache: "no-store" }).then(function (r) { return r.json(); }).then(function (doc) {
        next = doc.next;
        let changed = false;
        for (const u of doc.updates) if (apply(u)) changed = true;
        clockSeen();
        app.dataset.liveUpdates = String(next);
        if (changed) build();
        render(liveTime());
        if (doc.error) status.textContent = "live: " + doc.error;
        if (doc.over) { over = true; status.textContent = "game over: loading the replay"; location.href = "/replay"; return; }
        if (!doc.error) setTimeout(poll, POLL_MS);
      }).catch(function (error) { status.textContent = "live: lost the viewer server (" + error + ")"; });
    }
    poll();
    requestAnimationFrame(tick);
  }
  const POLL_MS = 500;

  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", start);
  else start();
})();
