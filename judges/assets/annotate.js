(function () {
  var token = document.querySelector('meta[name="annotate-token"]').getAttribute("content");
  var modes = JSON.parse(document.getElementById("modes").textContent);
  var $ = function (id) { return document.getElementById(id); };
  var current = null, score = null, mode = null;
  function select(kind, value) {
    if (kind === "score") score = value; else mode = value;
    var buttons = document.querySelectorAll("button[data-" + kind + "]");
    Array.prototype.forEach.call(buttons, function (b) {
      b.setAttribute("aria-pressed", String(b.getAttribute("data-" + kind) === String(value)));
    });
    $("submit").disabled = !(current && score !== null && mode !== null);
  }
  function show(state) {
    current = state.item;
    $("progress").textContent = state.done + " of " + state.total + " rated by " + state.rater;
    $("progress").setAttribute("data-done", String(state.done));
    $("item").hidden = !current;
    $("finished").hidden = !!current;
    select("score", null); select("mode", null); $("comment").value = "";
    if (!current) return;
    $("item").setAttribute("data-index", String(current.index));
    $("position").textContent = "item " + (state.done + 1) + " (sample #" + current.index + ", " + current.question_type + ")";
    $("telemetry").textContent = current.telemetry;
    $("question").textContent = current.question;
    $("answer").textContent = current.answer;
    $("bev").hidden = !current.bev; if (current.bev) $("bev").src = current.bev;
    $("cam").hidden = !current.cam; if (current.cam) $("cam").src = current.cam;
  }
  function error(text) { $("error").textContent = text; $("error").hidden = !text; }
  function load() {
    fetch("/api/state").then(function (r) { return r.json(); }).then(show).catch(function (e) { error(String(e)); });
  }
  function submit() {
    if (!current || score === null || mode === null) return;
    $("submit").disabled = true;
    fetch("/api/rate", {method: "POST", headers: {"Content-Type": "application/json", "X-Annotate-Token": token},
      body: JSON.stringify({index: current.index, score: score, failure_mode: mode, comment: $("comment").value})})
      .then(function (r) { return r.json().then(function (body) { return [r.ok, body]; }); })
      .then(function (res) { if (res[0]) { error(""); show(res[1]); } else { error(res[1].error); load(); } })
      .catch(function (e) { error(String(e)); });
  }
  Array.prototype.forEach.call(document.querySelectorAll("button[data-score]"), function (b) {
    b.addEventListener("click", function () { select("score", Number(b.getAttribute("data-score"))); });
  });
  Array.prototype.forEach.call(document.querySelectorAll("button[data-mode]"), function (b) {
    b.addEventListener("click", function () { select("mode", b.getAttribute("data-mode")); });
  });
  $("submit").addEventListener("click", submit);
  document.addEventListener("keydown", function (ev) {
    if (ev.target === $("comment")) {
      if (ev.key === "Enter" && (ev.ctrlKey || ev.metaKey)) { ev.preventDefault(); submit(); }
      if (ev.key === "Escape") $("comment").blur();
      return;
    }
    if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
    if (/^[1-5]$/.test(ev.key)) { select("score", Number(ev.key)); return; }
    if (ev.key === "Enter") { ev.preventDefault(); submit(); return; }
    if (ev.key === "t") { ev.preventDefault(); $("comment").focus(); return; }
    var hit = modes.filter(function (m) { return m[2] === ev.key; })[0];
    if (hit) select("mode", hit[0]);
  });
  load();
})();
