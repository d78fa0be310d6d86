(function () {
  var data = JSON.parse(document.getElementById("viewer-data").textContent);
  var $ = function (id) { return document.getElementById(id); };
  var PAGE = 1000;  // rows drawn at a time: thousands of rows would make every filter slow
  var state = {config: data.order[0], sortKey: null, asc: true, limit: PAGE};
  function option(select, value, text) {
    var o = document.createElement("option"); o.value = value; o.textContent = text; select.appendChild(o);
  }
  function fill(select, items) {
    while (select.firstChild) select.removeChild(select.firstChild);
    items.forEach(function (it) { option(select, it[0], it[1]); });
  }
  function cfg() { return data.configs[state.config]; }
  function setupConfig() {
    var c = cfg();
    fill($("f-run"), c.runs.map(function (r, k) { return [String(k), r.name]; }));
    fill($("f-type"), [["", "any type"]].concat(c.types.map(function (t) { return [t, t]; })));
    fill($("f-rule"), [["", "any"], ["none", "no rule fired"], ["some", "any rule fired"]].concat(
      c.rules.map(function (r) { return [r, r]; })));
    var cells = [["", "any"]];
    c.actions.forEach(function (t, i) {
      c.actions.concat(["unread"]).forEach(function (p, j) {
        cells.push([i + ":" + (j < c.actions.length ? j : -1), "truth " + t + " / read " + p]);
      });
    });
    fill($("f-cell"), cells);
    $("f-cell").disabled = !c.actions.length;
    var head = $("head");
    while (head.firstChild) head.removeChild(head.firstChild);
    var cols = [["id", "id"], ["type", "type"], ["frame", "frame"]];
    c.runs.forEach(function (r, k) {
      cols.push(["a" + k, r.name + ": read answer"], ["p" + k, "parsed"], ["c" + k, "correct"],
                ["r" + k, "rules"], ["j" + k, "judge"]);
    });
    cols.forEach(function (col) {
      var th = document.createElement("th"); th.textContent = col[1]; th.setAttribute("data-key", col[0]);
      th.title = "click to sort";
      th.addEventListener("click", function () {
        state.asc = state.sortKey === col[0] ? !state.asc : true; state.sortKey = col[0]; render();
      });
      head.appendChild(th);
    });
    var warn = $("warnings");
    while (warn.firstChild) warn.removeChild(warn.firstChild);
    c.runs.forEach(function (r) {
      r.mismatches.forEach(function (m) {
        var li = document.createElement("li"); li.textContent = r.name + ": " + m; warn.appendChild(li);
      });
    });
    $("warnbox").hidden = !warn.firstChild;
  }
  function value(rec, key) {
    if (key === "id") return rec[0];
    if (key === "type") return rec[1];
    if (key === "frame") return rec[2];
    var run = rec[4][Number(key.slice(1))];
    if (!run) return null;
    var v = run[key[0]];
    if (Array.isArray(v)) return v.join(",");
    return v === undefined ? null : v;
  }
  function keep(rec) {
    var k = Number($("f-run").value || 0), run = rec[4][k];
    var type = $("f-type").value, result = $("f-result").value, rule = $("f-rule").value;
    var cell = $("f-cell").value, parsed = $("f-parsed").value;
    var q = $("f-search").value.trim().toLowerCase();
    if (type && rec[1] !== type) return false;
    if (q && rec[0].toLowerCase().indexOf(q) < 0 && rec[2].toLowerCase().indexOf(q) < 0) return false;
    if (!run) return !(result || rule || cell || parsed);
    if (result === "correct" && run.c !== 1) return false;
    if (result === "wrong" && run.c !== 0) return false;
    if (result === "unchecked" && run.c !== null) return false;
    if (parsed === "yes" && run.p !== 1) return false;
    if (parsed === "no" && run.p !== 0) return false;
    if (rule === "none" && run.r.length) return false;
    if (rule === "some" && !run.r.length) return false;
    if (rule && rule !== "none" && rule !== "some" && run.r.indexOf(rule) < 0) return false;
    if (cell) {
      var parts = cell.split(":");
      if (run.t !== Number(parts[0]) || run.x !== Number(parts[1])) return false;
    }
    return true;
  }
  function mark(v) { return v === 1 ? "yes" : (v === 0 ? "no" : "n/a"); }
  function render() {
    var c = cfg(), recs = c.records.filter(keep);
    if (state.sortKey) {
      var key = state.sortKey, asc = state.asc;
      recs = recs.slice().sort(function (a, b) {
        var x = value(a, key), y = value(b, key);
        if (x === null && y === null) return 0;
        if (x === null) return 1;
        if (y === null) return -1;
        var r = x < y ? -1 : (x > y ? 1 : 0);
        return asc ? r : -r;
      });
    }
    var body = $("rows"), frag = document.createDocumentFragment();
    while (body.firstChild) body.removeChild(body.firstChild);
    recs.slice(0, state.limit).forEach(function (rec) {
      var tr = document.createElement("tr"), td = document.createElement("td"), a = document.createElement("a");
      a.href = rec[3]; a.textContent = rec[0]; td.appendChild(a); tr.appendChild(td);
      [rec[1], rec[2]].forEach(function (t) { var d = document.createElement("td"); d.textContent = t; tr.appendChild(d); });
      c.runs.forEach(function (r, k) {
        var run = rec[4][k];
        var cells = run ? [run.a, mark(run.p), mark(run.c), run.r.join(", "), run.j === null ? (run.e || "") : String(run.j) + (run.g.length ? " (" + run.g.join(", ") + ")" : "")]
                        : ["no prediction", "", "", "", ""];
        cells.forEach(function (t, i) {
          var d = document.createElement("td"); d.textContent = t;
          if (i === 1 || i === 2) d.className = t === "yes" ? "ok" : (t === "no" ? "bad" : "na");
          tr.appendChild(d);
        });
      });
      frag.appendChild(tr);
    });
    body.appendChild(frag);
    var shown = Math.min(recs.length, state.limit);
    $("count").textContent = recs.length + " of " + c.records.length + " records" +
      (shown < recs.length ? " (showing the first " + shown + ")" : "");
    $("count").setAttribute("data-n", String(recs.length));
    $("more").hidden = shown >= recs.length;
  }
  function reset() { state.limit = PAGE; render(); }
  $("more").addEventListener("click", function () { state.limit += PAGE; render(); });
  var configSelect = $("f-config");
  fill(configSelect, data.order.map(function (c) { return [c, c]; }));
  configSelect.addEventListener("change", function () {
    state.config = configSelect.value; state.sortKey = null; setupConfig(); reset();
  });
  ["f-run", "f-type", "f-result", "f-rule", "f-cell", "f-parsed"].forEach(function (id) { $(id).addEventListener("change", reset); });
  $("f-search").addEventListener("input", reset);
  setupConfig(); render();
})();
