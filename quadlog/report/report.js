/* quadlog report charts: draws the panels of the JSON in #qd-data with the vendored uPlot.
 *
 * Every time chart shares one cursor (the legend of every chart reads the values at the same
 * time) and one zoom: drag to zoom in x, mouse wheel to zoom about the cursor, shift + drag
 * to pan, double-click (or the "reset zoom" button) for the whole run. Clicking a legend entry
 * hides / shows its series. Shaded intervals, reference lines, event markers and the part of a
 * diverged run after its divergence are drawn by hooks on the canvas.
 */
(function () {
  "use strict";
  var el = document.getElementById("qd-data");
  if (!el || typeof uPlot === "undefined") { return; }
  var SPEC = JSON.parse(el.textContent);
  var state = {charts: [], groups: {}, ready: false};
  window.QUADLOG = state;
  var cache = {};

  function decode(run, key) {
    var ck = run + "/" + key;
    if (cache[ck]) { return cache[ck]; }
    var b = atob(SPEC.runs[run].cols[key]);
    var u = new Uint8Array(b.length);
    for (var i = 0; i < b.length; i++) { u[i] = b.charCodeAt(i); }
    var a = key.charAt(0) === "x" ? new Float64Array(u.buffer) : new Float32Array(u.buffer);
    var out = new Array(a.length);
    for (var j = 0; j < a.length; j++) { out[j] = a[j] !== a[j] ? null : a[j]; }
    cache[ck] = out;
    return out;
  }

  function fmt(v) {
    if (v == null || v !== v) { return "--"; }
    var a = Math.abs(v);
    if (a !== 0 && (a < 1e-3 || a >= 1e5)) {
      return v.toExponential(3).replace(/\.?0+e/, "e").replace("e+", "e");
    }
    return Number(v.toPrecision(4)).toString();
  }

  var DASHES = [[], [7, 4], [2, 3], [10, 3, 2, 3], [4, 4]];

  function hexA(c, a) {
    var n = parseInt(c.slice(1), 16);
    return "rgba(" + ((n >> 16) & 255) + "," + ((n >> 8) & 255) + "," + (n & 255) + "," + a + ")";
  }

  function buildData(ch) {
    // one table per run: [x, y...]; several runs are joined on their x (uPlot.join)
    var nruns = SPEC.runs.length;
    var tables = [], series = [{}], bands = [], meta = [];
    for (var r = 0; r < nruns; r++) {
      var xkey = null, cols = [];
      ch.series.forEach(function (s, si) {
        var pr = s.runs[String(r)];
        if (!pr) { return; }
        xkey = pr.x;
        cols.push({s: s, si: si, keys: pr.y});
      });
      if (xkey === null) { continue; }
      var tab = [decode(r, xkey)];
      var run = SPEC.runs[r];
      cols.forEach(function (cc) {
        var s = cc.s;
        var colour = nruns > 1 ? run.color : s.color;
        var dash = nruns > 1 ? DASHES[cc.si % DASHES.length] : (s.dash ? [7, 4] : []);
        var label = nruns > 1 ? run.name + ": " + s.label : s.label;
        if (run.diverged_at_s != null) { label += " (diverged at " + fmt(run.diverged_at_s) + " s)"; }
        var base = {label: label, stroke: colour, width: s.width, dash: dash, spanGaps: false,
                    points: {show: false}, value: function (u, v) { return fmt(v); }};
        if (s.step) { base.paths = uPlot.paths.stepped({align: 1}); }
        if (s.sparse) { base.spanGaps = true; base.points = {show: true, size: 4, width: 1}; }
        if (s.envelope) {
          var mean = decode(r, cc.keys[0]), lo = decode(r, cc.keys[1]), hi = decode(r, cc.keys[2]);
          tab.push(mean, hi, lo);
          var k = series.length;
          series.push(base);
          series.push({label: s.label + " max", stroke: hexA(colour, 0.25), width: 0.5, qd: "band",
                       points: {show: false}, value: function (u, v) { return fmt(v); }});
          series.push({label: s.label + " min", stroke: hexA(colour, 0.25), width: 0.5, qd: "band",
                       points: {show: false}, value: function (u, v) { return fmt(v); }});
          bands.push({series: [k + 1, k + 2], fill: hexA(colour, 0.18)});
        } else {
          tab.push(decode(r, cc.keys[0]));
          series.push(base);
        }
      });
      tables.push(tab);
      meta.push(r);
    }
    var data;
    if (tables.length === 1) { data = tables[0]; }
    else { data = uPlot.join(tables); }
    if (ch.log) {  // a log axis cannot show values <= 0
      for (var i = 1; i < data.length; i++) {
        data[i] = Array.prototype.map.call(data[i], function (v) { return v != null && v > 0 ? v : null; });
      }
    }
    return {data: data, series: series, bands: bands, runs: meta};
  }

  function drawShades(u, ch) {
    var ctx = u.ctx, top = u.bbox.top, h = u.bbox.height;
    ctx.save();
    ch.shades.forEach(function (sh) {
      ctx.fillStyle = hexA(sh.color, 0.16);
      sh.iv.forEach(function (iv) {
        var a = u.valToPos(iv[0], "x", true), b = u.valToPos(iv[1], "x", true);
        a = Math.max(a, u.bbox.left); b = Math.min(b, u.bbox.left + u.bbox.width);
        if (b > a - 1) { ctx.fillRect(a, top, Math.max(b - a, 1), h); }
      });
    });
    if (ch.time) { drawPhases(u); drawMessages(u); }
    if (ch.time) {
      SPEC.runs.forEach(function (run) {
        if (run.diverged_at_s == null) { return; }
        var a = Math.max(u.valToPos(run.diverged_at_s, "x", true), u.bbox.left);
        var right = u.bbox.left + u.bbox.width;
        if (a >= right) { return; }
        ctx.fillStyle = "rgba(0,0,0,0.07)";
        ctx.fillRect(a, top, right - a, h);
        ctx.strokeStyle = "rgba(0,0,0,0.18)";
        ctx.lineWidth = 1;
        ctx.beginPath();
        for (var x = a - h; x < right; x += 12 * devicePixelRatio) {
          ctx.moveTo(Math.max(x, a), top + h - Math.max(0, a - x));
          ctx.lineTo(Math.min(x + h, right), top + Math.max(0, x + h - right));
        }
        ctx.stroke();
      });
    }
    ctx.restore();
  }

  // The flight's phases (airborne, on the ground, disarmed) and the autopilot's modes as two
  // thin bands along the top of a time chart, from the first run that has them; a mode's name
  // is written in its band where it fits.
  function drawPhases(u) {
    var run = null;
    for (var i = 0; i < SPEC.runs.length; i++) { if (SPEC.runs[i].phases) { run = SPEC.runs[i]; break; } }
    if (!run) { return; }
    var ctx = u.ctx, dpr = devicePixelRatio, top = u.bbox.top, hb = 5 * dpr;
    var left = u.bbox.left, right = u.bbox.left + u.bbox.width;
    function span(a, b) {
      var x0 = Math.max(u.valToPos(a, "x", true), left), x1 = Math.min(u.valToPos(b, "x", true), right);
      return x1 > x0 ? [x0, x1] : null;
    }
    var ph = run.phases;
    ph.spans.forEach(function (sp) {
      var s = span(sp[0], sp[1]);
      if (!s) { return; }
      ctx.fillStyle = hexA(ph.colors[sp[2]] || "#DDDDDD", 0.85);
      ctx.fillRect(s[0], top, s[1] - s[0], hb);
    });
    ctx.font = (9 * dpr) + "px system-ui,sans-serif";
    ph.modes.forEach(function (m, k) {
      var s = span(m[0], m[1]);
      if (!s) { return; }
      ctx.fillStyle = k % 2 ? "rgba(120,120,120,0.28)" : "rgba(120,120,120,0.14)";
      ctx.fillRect(s[0], top + hb, s[1] - s[0], 2 * hb);
      var w = ctx.measureText(m[2]).width;
      if (w + 4 * dpr < s[1] - s[0]) {
        ctx.fillStyle = "#333"; ctx.textAlign = "left";
        ctx.fillText(m[2], s[0] + 2 * dpr, top + 3 * hb - 2 * dpr);
      }
    });
  }

  // The log's warnings and errors: a small triangle each along the bottom of a time chart,
  // coloured by severity (the Log section's table has their text).
  function drawMessages(u) {
    var run = SPEC.runs[0];
    if (!run || !run.messages) { return; }
    var ctx = u.ctx, dpr = devicePixelRatio, y = u.bbox.top + u.bbox.height, s = 5 * dpr;
    run.messages.forEach(function (m) {
      var x = u.valToPos(m[0], "x", true);
      if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) { return; }
      ctx.fillStyle = run.level_colors[String(m[1])] || "#555";
      ctx.beginPath(); ctx.moveTo(x, y - s * 1.6); ctx.lineTo(x - s, y); ctx.lineTo(x + s, y);
      ctx.closePath(); ctx.fill();
    });
  }

  function drawMarks(u, ch) {
    var ctx = u.ctx, top = u.bbox.top, h = u.bbox.height, dpr = devicePixelRatio;
    ctx.save();
    ctx.font = (10 * dpr) + "px system-ui,sans-serif";
    ch.refs.forEach(function (rf) {
      if (ch.log && rf.y <= 0) { return; }
      var y = u.valToPos(rf.y, "y", true);
      if (y < top || y > top + h) { return; }
      ctx.strokeStyle = rf.color; ctx.lineWidth = 1.2 * dpr; ctx.setLineDash([4 * dpr, 3 * dpr]);
      ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
      if (rf.label) {
        ctx.fillStyle = rf.color; ctx.textAlign = "right";
        ctx.fillText(rf.label, u.bbox.left + u.bbox.width - 4 * dpr, y - 3 * dpr);
        ctx.textAlign = "left";
      }
    });
    if (ch.time) {
      var lab = layoutEvents(u, ctx, dpr);
      u.qdLabels = lab.map(function (l) { return l.box; });
      lab.forEach(function (l) {
        var ev = l.ev;
        ctx.strokeStyle = ev.color; ctx.lineWidth = 1.2 * dpr; ctx.setLineDash([2 * dpr, 2 * dpr]);
        ctx.beginPath(); ctx.moveTo(l.x, top); ctx.lineTo(l.x, top + h); ctx.stroke();
        if (l.row < 0) { return; }  // no room: the section's event key names it
        ctx.fillStyle = ev.color;
        ctx.textAlign = "left";
        ctx.fillText(l.text, l.box[0], l.box[1] + l.box[3] - 2 * dpr);
      });
    }
    ctx.restore();
  }

  // Event labels: every run's events, sorted by x; each label takes the first row (from the
  // top) where it does not overlap a label already placed; labels that find no row are left
  // out (the line stays; the event key of the section names them). Returns the placed boxes
  // [x, y, w, h] in canvas pixels (kept on the chart for the browser tests).
  function layoutEvents(u, ctx, dpr) {
    var left = u.bbox.left, right = u.bbox.left + u.bbox.width, top = u.bbox.top;
    var ph = null;  // below the phase bands
    SPEC.runs.forEach(function (r) { ph = ph || r.phases; });
    if (ph) { top += (ph.modes.length ? 16 : 6) * dpr; }
    var lh = 12 * dpr, gap = 4 * dpr, pad = 3 * dpr;
    var rows = Math.max(1, Math.floor(u.bbox.height * 0.5 / lh));
    var items = [];
    SPEC.runs.forEach(function (run) {
      run.events.forEach(function (ev) {
        var x = u.valToPos(ev.t, "x", true);
        if (x < left || x > right) { return; }
        var text = SPEC.runs.length > 1 ? run.name + ": " + ev.label : ev.label;
        items.push({ev: ev, x: x, text: text, w: ctx.measureText(text).width});
      });
    });
    items.sort(function (a, b) { return a.x - b.x; });
    var placed = [];
    items.forEach(function (it) {
      var x0 = it.x + pad;
      if (x0 + it.w > right) { x0 = it.x - pad - it.w; }  // keep it inside the plot
      x0 = Math.max(x0, left);
      it.row = -1;
      for (var r = 0; r < rows; r++) {
        var y0 = top + r * lh + 1;
        var clash = placed.some(function (p) {
          return p.box[1] === y0 && x0 < p.box[0] + p.box[2] + gap && p.box[0] < x0 + it.w + gap;
        });
        if (!clash) { it.row = r; it.box = [x0, y0, it.w, lh - 1]; placed.push(it); break; }
      }
    });
    return items;
  }

  function keyLine(ch) {
    var items = [];
    ch.shades.forEach(function (sh) {
      items.push('<span class="key"><i style="background:' + hexA(sh.color, 0.3) + '"></i>' +
                 esc(sh.label) + " (shaded)</span>");
    });
    return items.join(" ");
  }

  function esc(s) {
    return String(s).replace(/[&<>"]/g, function (c) {
      return {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c];
    });
  }

  var syncing = false;
  function syncScales(u, key) {
    if (key !== "x" || syncing) { return; }
    var g = state.groups[u.qdSync] || [];
    var mn = u.scales.x.min, mx = u.scales.x.max;
    syncing = true;
    try {
      g.forEach(function (o) {
        if (o !== u && (o.scales.x.min !== mn || o.scales.x.max !== mx)) {
          o.setScale("x", {min: mn, max: mx});
        }
      });
    } finally { syncing = false; }
  }

  function interact(u) {
    var over = u.over;
    over.addEventListener("wheel", function (e) {
      e.preventDefault();
      var rect = over.getBoundingClientRect();
      var xv = u.posToVal(e.clientX - rect.left, "x");
      var mn = u.scales.x.min, mx = u.scales.x.max;
      var f = e.deltaY < 0 ? 0.75 : 1 / 0.75;
      u.setScale("x", {min: xv - (xv - mn) * f, max: xv + (mx - xv) * f});
    }, {passive: false});
    var pan = null;
    u.root.addEventListener("mousedown", function (e) {
      if (!e.shiftKey) { return; }
      e.stopPropagation(); e.preventDefault();
      pan = {x: e.clientX, min: u.scales.x.min, max: u.scales.x.max};
    }, true);
    window.addEventListener("mousemove", function (e) {
      if (!pan) { return; }
      var dx = (e.clientX - pan.x) / u.bbox.width * devicePixelRatio * (pan.max - pan.min);
      u.setScale("x", {min: pan.min - dx, max: pan.max - dx});
    });
    window.addEventListener("mouseup", function () { pan = null; });
  }

  // At most MAX_LEGEND entries of a chart's legend are shown; the rest behind a "+N more"
  // toggle. The min/max lines of an envelope are never listed (the band belongs to its mean).
  var MAX_LEGEND = 3;
  function trimLegend(u) {
    var rows = u.root.querySelectorAll(".u-legend tr.u-series");
    var shown = 0, more = 0;
    for (var i = 1; i < rows.length; i++) {
      if (u.series[i] && u.series[i].qd === "band") { rows[i].classList.add("qd-band"); continue; }
      shown++;
      if (shown > MAX_LEGEND) { rows[i].classList.add("qd-more"); more++; }
    }
    u.qdLegend = {listed: Math.min(shown, MAX_LEGEND), more: more};
    if (!more) { return; }
    var leg = u.root.querySelector(".u-legend");
    leg.classList.add("qd-collapsed");
    var b = document.createElement("button");
    b.type = "button";
    b.className = "qd-more-btn";
    b.textContent = "+" + more + " more";
    b.setAttribute("aria-expanded", "false");
    b.addEventListener("click", function () {
      var open = leg.classList.toggle("qd-collapsed") === false;
      b.textContent = open ? "fewer" : "+" + more + " more";
      b.setAttribute("aria-expanded", open ? "true" : "false");
    });
    leg.parentNode.insertBefore(b, leg.nextSibling);
  }

  // Ticks of a linear y axis: the largest step of 1, 2, 2.5, 5 x 10^k that still gives at
  // least three ticks (two on a very short chart) at least 18 px apart. uPlot's own choice
  // keeps 30 px between ticks and can end with a single "0" on a short chart whose range sits
  // just inside a decade step.
  function linSplits(u, ai, mn, mx) {
    var span = mx - mn;
    if (!(span > 0) || !isFinite(span)) { return [mn]; }
    var px = u.bbox.height / devicePixelRatio;
    var want = px >= 70 ? 3 : 2;
    var p = Math.pow(10, Math.floor(Math.log10(span)) - 2);
    var steps = [1, 2, 2.5, 5], best = null;
    for (var k = 0; k < 5 && best === null; k++) {
      for (var i = steps.length - 1; i >= 0; i--) {
        var incr = steps[i] * p * Math.pow(10, 2 - k);
        var n = Math.floor(mx / incr + 1e-9) - Math.ceil(mn / incr - 1e-9) + 1;
        if (n >= want && px * incr / span >= 18) { best = incr; break; }
      }
    }
    if (best === null) { best = steps[0] * p; }
    var out = [], first = Math.ceil(mn / best - 1e-9);
    for (var j = first; j * best <= mx + best * 1e-9 && out.length < 40; j++) {
      out.push(j === 0 ? 0 : Number((j * best).toPrecision(12)));
    }
    return out;
  }

  function width(div) { return Math.max(280, div.clientWidth - 4); }

  SPEC.panels.forEach(function (ps) {
    var box = document.getElementById(ps.panel + "-charts");
    if (!box) { return; }
    ps.charts.forEach(function (ch) {
      var d = buildData(ch);
      var div = document.createElement("div");
      div.className = "chart";
      box.appendChild(div);
      var opts = {
        width: width(div), height: ch.height,
        series: d.series, bands: d.bands,
        scales: {x: {time: false}, y: ch.log ? {distr: 3} : {}},
        axes: [{label: ch.xlabel, labelSize: 18, size: 36},
               {label: ch.ylabel, labelSize: 16, size: 70, labelFont: "600 11px system-ui,sans-serif",
                filter: ch.log ? function (u, splits) { return splits; } : undefined,
                splits: ch.log ? function (u, ai, mn, mx) {  // log axes: the decades only
                  var out = [];
                  if (!(mn > 0) || !(mx > 0)) { return out; }
                  for (var e = Math.ceil(Math.log10(mn) - 1e-9); e <= Math.floor(Math.log10(mx) + 1e-9); e++) {
                    out.push(Math.pow(10, e));
                  }
                  return out.length ? out : [mn, mx];
                } : linSplits,
                values: function (u, vals) {
                  return vals.map(function (v) {  // log axes: label the decades only
                    if (v == null) { return ""; }
                    if (ch.log && Math.abs(Math.log10(v) - Math.round(Math.log10(v))) > 1e-6) {
                      return "";
                    }
                    return fmt(v);
                  });
                }}],
        cursor: {sync: {key: ch.sync, setSeries: false}, drag: {x: true, y: false}},
        legend: {live: true},
        hooks: {
          drawClear: [function (u) { drawShades(u, ch); }],
          draw: [function (u) { drawMarks(u, ch); }],
          setScale: [syncScales]
        }
      };
      if (ch.log) {  // whole decades, with the positive reference lines (a band) in view
        opts.scales.y.range = function (u, mn, mx) {
          if (mn == null || mx == null || !(mn > 0) || !(mx > 0)) { return [0.1, 10]; }
          ch.refs.forEach(function (rf) {
            if (rf.y > 0) { mn = Math.min(mn, rf.y); mx = Math.max(mx, rf.y); }
          });
          var lo = Math.floor(Math.log10(mn)), hi = Math.ceil(Math.log10(mx));
          if (hi <= lo) { hi = lo + 1; }
          return [Math.pow(10, lo), Math.pow(10, hi)];
        };
      }
      if (!ch.log) {  // the reference lines (gamma, the setpoint, limits) stay in view
        opts.scales.y.range = function (u, mn, mx) {
          if (mn == null || mx == null) { return [0, 1]; }
          ch.refs.forEach(function (rf) { mn = Math.min(mn, rf.y); mx = Math.max(mx, rf.y); });
          if (ch.ylim) {
            if (ch.ylim[0] != null) { mn = ch.ylim[0]; }
            if (ch.ylim[1] != null) { mx = ch.ylim[1]; }
          }
          var mag = Math.max(Math.abs(mn), Math.abs(mx));
          if (!(mx - mn > mag * 1e-6)) {  // (nearly) flat: a visible span around it
            var half = mag * 0.05 || 1e-3;
            mn -= half; mx += half;
          }
          var pad = (mx - mn) * 0.05;
          return [mn - pad, mx + pad];
        };
      }
      var u = new uPlot(opts, d.data, div);
      u.qdSync = ch.sync;
      (state.groups[ch.sync] = state.groups[ch.sync] || []).push(u);
      interact(u);
      trimLegend(u);
      var k = keyLine(ch);
      if (k) {
        var kd = document.createElement("div");
        kd.className = "chartkey";
        kd.innerHTML = k;
        div.appendChild(kd);
      }
      state.charts.push({panel: ps.panel, plot: u, points: d.data[0].length,
                         series: d.series.length - 1});
    });
  });

  var reset = document.getElementById("reset-zoom");
  if (reset) {
    reset.addEventListener("click", function () {
      state.charts.forEach(function (c) {
        var x = c.plot.data[0];
        if (x.length) { c.plot.setScale("x", {min: x[0], max: x[x.length - 1]}); }
      });
    });
  }
  var timer = null;
  window.addEventListener("resize", function () {
    clearTimeout(timer);
    timer = setTimeout(function () {
      state.charts.forEach(function (c) {
        c.plot.setSize({width: width(c.plot.root.parentNode), height: c.plot.height});
      });
    }, 100);
  });
  state.ready = true;
})();
