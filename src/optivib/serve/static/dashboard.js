/* optivib dashboard: polls the JSON API of `optivib serve` (samples incrementally, with `since`) and draws
   with uPlot.  Everything it shows comes from the store as text (textContent), never as markup. */
"use strict";
(function () {
  const POLL_MS = 1500;
  const TARGETS_EVERY = 4;  // polls between refreshes of the target list and its counts
  const PAGE = 5000;        // rows per /api/samples request
  const KEEP_ROWS = 500;    // alarm and event rows kept on the page
  const COLOR = {dx: "#1f77b4", dy: "#d62728"};
  const BAND = {dx: "rgba(31, 119, 180, 0.2)", dy: "rgba(214, 39, 40, 0.2)"};
  const TREND = ["#9467bd", "#2ca02c", "#ff7f0e", "#8c564b", "#17becf"];

  const query = new URLSearchParams(location.search);
  const windowS = Number(query.get("window")) > 0 ? Number(query.get("window")) : 120;
  const token = query.get("token") || sessionStorage.getItem("optivib-token") || "";
  if (query.has("token")) {  // out of the address bar and the history; kept for this tab only
    sessionStorage.setItem("optivib-token", token);
    query.delete("token");
    history.replaceState(null, "", location.pathname + (query.toString() ? "?" + query : ""));
  }
  let chosenRun = query.get("run") || "";  // "": follow the latest run
  let state = null;
  let updates = 0;

  const $ = (selector) => document.querySelector(selector);

  function el(tag, className, ...children) {
    const e = document.createElement(tag);
    if (className) e.className = className;
    e.append(...children.map((c) => (c instanceof Node ? c : String(c == null ? "" : c))));
    return e;
  }

  const fmt = (v, digits) => (v == null ? "–" : Number(v).toFixed(digits));
  const num = (v, digits) => el("td", "num", fmt(v, digits));

  function clock(t) {  // s since 1970 -> local "YYYY-MM-DD HH:MM:SS"
    if (t == null) return "–";
    const d = new Date(t * 1000);
    const p = (n) => String(n).padStart(2, "0");
    return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ` +
      `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
  }

  class ApiError extends Error {
    constructor(status, message) {
      super(message);
      this.status = status;
    }
  }

  async function api(route, params) {
    const q = new URLSearchParams();
    for (const [k, v] of Object.entries(params || {})) if (v != null) q.set(k, v);
    const response = await fetch(`api/${route}${q.toString() ? "?" + q : ""}`,
      {headers: token ? {Authorization: "Bearer " + token} : {}, cache: "no-store"});
    const body = await response.json().catch(() => null);
    if (!response.ok) throw new ApiError(response.status, (body && body.error) || `HTTP ${response.status}`);
    return body;
  }

  function setStatus(text, isError) {
    const s = $("#status");
    s.textContent = text;
    s.classList.toggle("error", !!isError);
  }

  const plotWidth = (box) => Math.max(280, box.clientWidth || 600);

  function displacementOptions(box, unit) {
    const edge = (label, color) => ({label, stroke: color, width: 1, points: {show: false}});
    return {
      width: plotWidth(box), height: 240,
      scales: {x: {time: false}},
      series: [
        {label: "t, s", value: (u, v) => fmt(v, 2)},
        {label: `dx, ${unit}`, stroke: COLOR.dx, width: 1.5, value: (u, v) => fmt(v, 4)},
        {label: `dy, ${unit}`, stroke: COLOR.dy, width: 1.5, value: (u, v) => fmt(v, 4)},
        edge("dx+2σ", BAND.dx), edge("dx−2σ", BAND.dx), edge("dy+2σ", BAND.dy), edge("dy−2σ", BAND.dy),
      ],
      bands: [{series: [3, 4], fill: BAND.dx}, {series: [5, 6], fill: BAND.dy}],
      axes: [{label: "source time, s"}, {label: `displacement, ${unit}`, size: 70}],
    };
  }

  function trendOptions(box, columns) {
    return {
      width: plotWidth(box), height: 160,
      scales: {x: {time: false}},
      series: [{label: "window end, s", value: (u, v) => fmt(v, 1)},
        ...columns.map((c, i) => ({label: `${c}, Hz`, stroke: TREND[i % TREND.length], width: 1.5,
          spanGaps: true, points: {show: true, size: 6}, value: (u, v) => fmt(v, 3)}))],
      axes: [{label: "window end, s"}, {label: "f, Hz", size: 60}],
    };
  }

  class Target {
    constructor(info) {
      this.name = info.target;
      this.info = info;
      this.since = info.last_t_s == null ? null : info.last_t_s - windowS;
      this.rows = [];
      this.cols = null;
      this.unit = null;
      this.plot = null;
      this.trend = null;
      this.trendKey = "";
      this.card = el("section", "panel target");
      this.card.dataset.target = this.name;
      this.summary = el("div", "summary");
      this.plotBox = el("div", "plot");
      this.peaksBox = el("div", "peaks");
      this.trendBox = el("div", "plot trend");
      this.card.append(el("h2", "", this.name), this.summary, el("div", "row",
        el("div", "", el("h3", "", `displacement, the last ${windowS} s (band: ±2σ)`), this.plotBox),
        el("div", "", el("h3", "", "spectrum peaks, latest window"), this.peaksBox,
          el("h3", "", "frequency trend (rank-0 peak)"), this.trendBox)));
      $("#targets").append(this.card);
    }

    destroy() {
      if (this.plot) this.plot.destroy();
      if (this.trend) this.trend.destroy();
      this.card.remove();
    }

    async update() {
      for (let page = 0; page < 20; page++) {
        const r = await api("samples", {run: state.run, target: this.name, since: this.since, limit: PAGE});
        if (!this.cols) this.cols = Object.fromEntries(r.columns.map((c, i) => [c, i]));
        for (const row of r.rows) this.rows.push(row);
        this.since = r.next_since;
        if (!r.more) break;
      }
      const C = this.cols;
      if (this.rows.length) {
        const start = this.rows[this.rows.length - 1][C.t_s] - windowS;
        const first = this.rows.findIndex((row) => row[C.t_s] >= start);
        if (first > 0) this.rows.splice(0, first);
      }
      if (this.unit !== "mm" && this.rows.some((row) => row[C.valid] === 1 && row[C.dx_mm] != null)) {
        this.unit = "mm";
      } else if (this.unit == null && this.rows.some((row) => row[C.valid] === 1)) {
        this.unit = "px";
      }
      this.draw();
      this.showSummary();
      this.showPeaks(await api("peaks", {run: state.run, target: this.name}));
    }

    draw() {
      if (this.unit == null) return;
      const C = this.cols;
      const mm = this.unit === "mm";
      const [kx, ky, ks] = mm ? [C.dx_mm, C.dy_mm, C.sigma_mm] : [C.dx_px, C.dy_px, C.sigma_px];
      const data = [[], [], [], [], [], [], []];
      for (const row of this.rows) {
        const ok = row[C.valid] === 1;
        const x = ok ? row[kx] : null;
        const y = ok ? row[ky] : null;
        const s = ok ? row[ks] : null;
        const band = (v, k) => (v == null || s == null ? null : v + k * 2 * s);
        data[0].push(row[C.t_s]);
        data[1].push(x);
        data[2].push(y);
        data[3].push(band(x, 1));
        data[4].push(band(x, -1));
        data[5].push(band(y, 1));
        data[6].push(band(y, -1));
      }
      if (this.plot && this.plot.unit === this.unit) {
        this.plot.setData(data);
      } else {
        if (this.plot) this.plot.destroy();
        this.plot = new uPlot(displacementOptions(this.plotBox, this.unit), data, this.plotBox);
        this.plot.unit = this.unit;
      }
    }

    showSummary() {
      const C = this.cols;
      const last = this.rows[this.rows.length - 1];
      const valid = this.rows.filter((row) => row[C.valid] === 1);
      const unit = this.unit || "px";
      const lastValid = valid[valid.length - 1];
      const value = (k) => {  // the newest valid sample: of the window, else of the run
        if (lastValid) return fmt(lastValid[C[`${k}_${unit}`]], 4);
        return this.info.last_valid == null ? "–" : fmt(this.info.last_valid[`${k}_${unit}`], 4);
      };
      this.card.classList.toggle("invalid", !!last && last[C.valid] !== 1);
      this.summary.textContent = [
        `${this.info.n} samples stored, ${this.info.n_valid} valid`,
        last ? `last t = ${fmt(last[C.t_s], 2)} s (${clock(last[C.t_utc])}): ${last[C.reason] || "?"}` : "no samples",
        `last valid dx ${value("dx")} ${unit}, dy ${value("dy")} ${unit}`,
        this.rows.length ? `valid ${fmt(100 * valid.length / this.rows.length, 1)} % of the window` : "",
      ].filter(Boolean).join(" · ");
    }

    showPeaks(p) {
      const columns = Object.keys(p.series).sort();
      const rows = [];
      for (const c of columns) {
        const s = p.series[c];
        for (const pk of s.latest.peaks) {
          rows.push(el("tr", "", el("td", "", c), num(pk.rank, 0), num(pk.f_hz, 3),
            el("td", "num", `${fmt(pk.amplitude, 4)} ${s.unit || ""}`),
            el("td", "", `${fmt(s.latest.t_start_s, 1)}–${fmt(s.latest.t_end_s, 1)} s`)));
        }
      }
      const head = el("tr", "", ...["column", "rank", "f, Hz", "amplitude", "window"].map((h) => el("th", "", h)));
      this.peaksBox.replaceChildren(rows.length ? el("table", "", el("thead", "", head), el("tbody", "", ...rows))
        : el("div", "empty", "no spectrum window yet"));
      const xs = [...new Set(columns.flatMap((c) => p.series[c].trend.t_end_s))].sort((a, b) => a - b);
      if (!xs.length) return;
      const data = [xs, ...columns.map((c) => {
        const tr = p.series[c].trend;
        const f = new Map(tr.t_end_s.map((t, i) => [t, tr.f_hz[i]]));
        return xs.map((x) => (f.has(x) ? f.get(x) : null));
      })];
      const key = columns.join("\n");
      if (this.trend && this.trendKey === key) {
        this.trend.setData(data);
      } else {
        if (this.trend) this.trend.destroy();
        this.trend = new uPlot(trendOptions(this.trendBox, columns), data, this.trendBox);
        this.trendKey = key;
      }
    }

    resize() {
      if (this.plot) this.plot.setSize({width: plotWidth(this.plotBox), height: 240});
      if (this.trend) this.trend.setSize({width: plotWidth(this.trendBox), height: 160});
    }
  }

  function reset(runId) {
    if (state) for (const t of state.targets.values()) t.destroy();
    for (const s of ["#targets", "#alarms tbody", "#events tbody", "#alarm-current"]) $(s).replaceChildren();
    state = {run: runId, targets: new Map(), alarmsAfter: 0, eventsAfter: 0, polls: 0};
  }

  function showRuns(runs, run) {
    $("#store").textContent = runs.store;
    const select = $("#run-select");
    if (select.options.length !== runs.runs.length + 1) {
      const options = runs.runs.map((r) => {
        const o = el("option", "", `${r.run_id}: ${r.source}`);
        o.value = String(r.run_id);
        return o;
      }).reverse();
      const latest = el("option", "", "latest");
      latest.value = "";
      select.replaceChildren(latest, ...options);
      select.value = chosenRun;
    }
    const running = run.status === "running";
    const frames = running ? Math.max(0, ...[...state.targets.values()].map((t) => t.info.n)) : run.frames;
    const items = [
      ["run", run.run_id], ["status", run.status + (run.stop_reason ? ` (${run.stop_reason})` : "")],
      ["source", `${run.source} (${run.kind})`], ["started", clock(run.started_utc)],
      ["stopped", running ? "–" : clock(run.stopped_utc)], ["frames", frames],
      ["dropped frames", run.dropped_frames], ["segments", run.segments],
      ["latency p50 / p95", run.latency_p50_s == null ? "–"
        : `${fmt(run.latency_p50_s * 1e3, 0)} / ${fmt(run.latency_p95_s * 1e3, 0)} ms`],
    ];
    $("#run-info").replaceChildren(...items.map(([k, v]) => el("div", k === "source" ? "wide" : "",
      el("dt", "", k), el("dd", "", v))));
  }

  async function updateTargets() {
    const r = await api("targets", {run: state.run});
    for (const info of r.targets) {
      const t = state.targets.get(info.target);
      if (t) t.info = info;
      else state.targets.set(info.target, new Target(info));
    }
    const none = $("#targets > .empty");
    if (r.targets.length && none) none.remove();
    else if (!r.targets.length && !none) $("#targets").append(el("div", "panel empty", "no samples yet"));
  }

  async function updateAlarms() {
    const a = await api("alarms", {run: state.run, after: state.alarmsAfter});
    const body = $("#alarms tbody");
    for (const r of a.alarms) {
      body.prepend(el("tr", r.state, el("td", "", clock(r.t_utc)), num(r.t_s, 2), el("td", "", r.target),
        el("td", "", r.rule), el("td", "", r.kind), el("td", "", r.state), num(r.value, 4), num(r.threshold, 4),
        el("td", "", r.message)));
      state.alarmsAfter = r.id;
    }
    while (body.children.length > KEEP_ROWS) body.lastElementChild.remove();
    $("#alarm-current").replaceChildren(...(a.current.length
      ? a.current.map((c) => el("span", "badge " + c.state, `${c.rule} @ ${c.target}: ${c.state} since ` +
        `${clock(c.t_utc)} (value ${fmt(c.value, 4)})`))
      : [el("span", "empty", "no alarm has changed in this run")]));
  }

  async function updateEvents() {
    const e = await api("events", {run: state.run, after: state.eventsAfter});
    const body = $("#events tbody");
    for (const r of e.events) {
      body.prepend(el("tr", "", el("td", "", clock(r.t_utc)), el("td", "", r.kind), num(r.frame, 0),
        el("td", "", r.detail)));
      state.eventsAfter = r.id;
    }
    while (body.children.length > KEEP_ROWS) body.lastElementChild.remove();
  }

  async function poll() {
    try {
      const runs = await api("runs");
      const runId = chosenRun ? Number(chosenRun) : runs.latest;
      const run = runs.runs.find((r) => r.run_id === runId);
      if (!run) {
        setStatus(chosenRun ? `run ${chosenRun}: not in the store` : "waiting for a run", !!chosenRun);
        return;
      }
      if (!state || state.run !== runId) reset(runId);
      if (state.polls % TARGETS_EVERY === 0) await updateTargets();
      showRuns(runs, run);
      for (const t of state.targets.values()) await t.update();
      await updateAlarms();
      await updateEvents();
      state.polls += 1;
      updates += 1;
      document.body.dataset.updates = String(updates);
      setStatus(`updated ${clock(Date.now() / 1000)}`);
    } catch (err) {
      setStatus(err.status === 401 ? "unauthorized: open this page as /?token=<token>" : `error: ${err.message}`,
        true);
      console.error("optivib dashboard:", err);
    } finally {
      setTimeout(poll, POLL_MS);
    }
  }

  $("#run-select").addEventListener("change", (ev) => {
    chosenRun = ev.target.value;
    const q = new URLSearchParams(location.search);
    if (chosenRun) q.set("run", chosenRun);
    else q.delete("run");
    history.replaceState(null, "", location.pathname + (q.toString() ? "?" + q : ""));
  });
  window.addEventListener("resize", () => {
    if (state) for (const t of state.targets.values()) t.resize();
  });
  poll();
})();
