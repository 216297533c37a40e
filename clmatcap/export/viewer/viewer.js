// clmatcap viewer: WebGL2 rendering of a MatCap decomposition with live edits.
// Everything it uses is in the page: the data in #clmatcap-data (written by
// clmatcap/export/viewer.py), the shader clmatcap.glsl inside it.  The edit
// state maps one to one onto clmatcap's edit JSON (exportEdits), so the
// page and `clmatcap render` / `bake` speak one edit language.
'use strict';
(function () {
    const DATA = JSON.parse(document.getElementById('clmatcap-data').textContent);
    const NAMES = ['low', 'high'];
    const errors = [];
    window.addEventListener('error', (e) => errors.push('error: ' + e.message));
    const consoleError = console.error.bind(console);
    console.error = (...args) => { errors.push('console.error: ' + args.join(' ')); consoleError(...args); };
    const $ = (id) => document.getElementById(id);
    const setStatus = (text) => { $('status').textContent = text; };

    const canvas = $('canvas');
    const gl = canvas.getContext('webgl2', { preserveDrawingBuffer: true, antialias: false, premultipliedAlpha: false });
    if (!gl) {
        setStatus('WebGL2 is not available in this browser');
        errors.push('no WebGL2');
    }

    // ------------------------------------------------------------------ maths
    function identity() { return [1, 0, 0, 0, 1, 0, 0, 0, 1]; }
    function matmul(a, b) {
        const c = new Array(9).fill(0);
        for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) for (let k = 0; k < 3; k++) c[3 * i + j] += a[3 * i + k] * b[3 * k + j];
        return c;
    }
    // Right-handed rotation by deg about axis ('x', 'y', 'z' or [x, y, z]), Rodrigues (appearance.rotation_matrix).
    function rotationMatrix(axis, deg) {
        let a = typeof axis === 'string' ? { x: [1, 0, 0], y: [0, 1, 0], z: [0, 0, 1] }[axis.toLowerCase()] : axis;
        const len = Math.hypot(a[0], a[1], a[2]);
        a = a.map((v) => v / len);
        const t = deg * Math.PI / 180, s = Math.sin(t), c1 = 1 - Math.cos(t);
        const k = [0, -a[2], a[1], a[2], 0, -a[0], -a[1], a[0], 0];
        const k2 = matmul(k, k);
        return identity().map((v, i) => v + s * k[i] + c1 * k2[i]);
    }
    // Axis and angle (degrees) of a rotation matrix; null for the identity.
    function axisAngle(r) {
        const cos = Math.max(-1, Math.min(1, (r[0] + r[4] + r[8] - 1) / 2));
        const angle = Math.acos(cos);
        if (angle < 1e-9) return null;
        let axis = [r[7] - r[5], r[2] - r[6], r[3] - r[1]];
        if (Math.sin(angle) < 1e-6) { // half turn: the axis from the symmetric part
            const d = [r[0], r[4], r[8]].map((v) => Math.sqrt(Math.max(0, (v + 1) / 2)));
            const i = d.indexOf(Math.max(...d));
            axis = [0, 1, 2].map((j) => (j === i ? d[i] : (r[3 * i + j] + r[3 * j + i]) / (4 * d[i])));
        }
        const len = Math.hypot(...axis);
        return { axis: axis.map((v) => v / len), degrees: angle * 180 / Math.PI };
    }
    function b64bytes(s) {
        const bin = atob(s);
        const out = new Uint8Array(bin.length);
        for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
        return out;
    }
    function bytesB64(bytes) {
        let s = '';
        for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
        return btoa(s);
    }

    // ------------------------------------------------------------------ WebGL
    const VERTEX = `#version 300 es
in vec3 aPos;
in vec3 aNormal;
out vec3 vNormal;
void main() { vNormal = aNormal; gl_Position = vec4(aPos, 1.0); }`;
    const FRAGMENT = `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
${DATA.glsl}
uniform int uMode;            // 0: sphere, 1: normal map, 2: mesh
uniform vec3 uDisk;
uniform float uFrameHeight;
uniform highp sampler2D uNormalMap;
in vec3 vNormal;
out vec4 fragColor;
void main() {
    vec3 n = vNormal;
    if (uMode == 0) {
        if (!clmatcapSphereNormal(gl_FragCoord.xy, uDisk, uFrameHeight, n)) { fragColor = vec4(0.0); return; }
    } else if (uMode == 1) {
        vec4 t = texelFetch(uNormalMap, ivec2(gl_FragCoord.xy), 0);
        if (t.a < 0.5 || dot(t.xyz, t.xyz) == 0.0) { fragColor = vec4(0.0); return; }
        n = t.xyz;
    }
    fragColor = vec4(clmatcapEncodeSrgb(clamp(clmatcapShade(n), 0.0, 1.0)), 1.0);
}`;

    function compile(type, source) {
        const s = gl.createShader(type);
        gl.shaderSource(s, source);
        gl.compileShader(s);
        if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error('shader: ' + gl.getShaderInfoLog(s));
        return s;
    }
    let program = null;
    const loc = {};
    const textures = [];     // per decomposition: {low, high}
    const meshes = {};
    let quad = null;
    let normalMap = null;    // {texture, width, height}

    function mapTexture(tex) {
        const t = gl.createTexture();
        gl.bindTexture(gl.TEXTURE_2D, t);
        gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
        gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB16F, tex.width, tex.height, 0, gl.RGB, gl.HALF_FLOAT,
            new Uint16Array(b64bytes(tex.data).buffer));
        for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, p, gl.NEAREST);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
        gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
        return t;
    }
    function vertexArray(positions, normals, indices) {
        const vao = gl.createVertexArray();
        gl.bindVertexArray(vao);
        const attrs = [[loc.aPos, positions], [loc.aNormal, normals]];
        for (const [where, values] of attrs) {
            if (where < 0 || !values) continue;
            gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
            gl.bufferData(gl.ARRAY_BUFFER, values, gl.STATIC_DRAW);
            gl.enableVertexAttribArray(where);
            gl.vertexAttribPointer(where, 3, gl.FLOAT, false, 0, 0);
        }
        gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
        gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, indices, gl.STATIC_DRAW);
        gl.bindVertexArray(null);
        return { vao, count: indices.length };
    }
    function setup() {
        program = gl.createProgram();
        gl.attachShader(program, compile(gl.VERTEX_SHADER, VERTEX));
        gl.attachShader(program, compile(gl.FRAGMENT_SHADER, FRAGMENT));
        gl.linkProgram(program);
        if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error('link: ' + gl.getProgramInfoLog(program));
        loc.aPos = gl.getAttribLocation(program, 'aPos');
        loc.aNormal = gl.getAttribLocation(program, 'aNormal');
        for (const u of ['clmMapLow', 'clmMapHigh', 'clmMu[0]', 'clmLevel[0]', 'clmRotation[0]', 'clmAlpha0[0]',
            'clmHsv[0]', 'clmIntensity[0]', 'clmSilhouette[0]', 'clmEncoded', 'uMode', 'uDisk', 'uFrameHeight',
            'uNormalMap']) loc[u.replace('[0]', '')] = gl.getUniformLocation(program, u);
        for (const dec of DATA.decompositions) {
            textures.push({ low: mapTexture(dec.components.low.texture), high: mapTexture(dec.components.high.texture) });
            for (const n of NAMES) delete dec.components[n].texture; // uploaded: free the base64
        }
        quad = vertexArray(new Float32Array([-1, -1, 0, 1, -1, 0, 1, 1, 0, -1, 1, 0]), null, new Uint32Array([0, 1, 2, 0, 2, 3]));
        for (const [kind, m] of Object.entries(DATA.meshes)) {
            meshes[kind] = vertexArray(new Float32Array(b64bytes(m.positions).buffer),
                new Float32Array(b64bytes(m.normals).buffer), new Uint32Array(b64bytes(m.indices).buffer));
        }
    }

    // ------------------------------------------------------------------ state
    function defaultComponent() {
        return { source: 0, hue: 0, saturation: 1, value: 1, intensity: 1, level: 0, silhouette: null };
    }
    const state = { shape: 'sphere', size: DATA.size, rotation: identity(), low: defaultComponent(), high: defaultComponent() };

    function component(name) {
        const c = state[name];
        return DATA.decompositions[c.source].components[name];
    }

    function resize() {
        let w = state.size, h = state.size;
        if (state.shape === 'normalmap' && normalMap) { w = normalMap.width; h = normalMap.height; }
        if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    }

    function draw() {
        resize();
        gl.viewport(0, 0, canvas.width, canvas.height);
        gl.clearColor(0, 0, 0, 0);
        gl.clearDepth(1);
        gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
        gl.useProgram(program);
        const mu = [], level = [], rot = [], alpha0 = [], hsv = [], intensity = [], sil = [];
        NAMES.forEach((name, i) => {
            const c = state[name], comp = component(name);
            const k = Math.max(0, Math.min(comp.levels.length - 1, c.level | 0));
            mu.push(comp.levels[k].mu);
            level.push(k);
            const r = state.rotation; // column-major for GLSL
            rot.push(r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8]);
            alpha0.push(...comp.base_color);
            hsv.push(c.hue, c.saturation, c.value);
            intensity.push(c.intensity);
            const s = c.silhouette;
            sil.push(...(s ? [1, s.theta0 * Math.PI / 180, s.m1, s.alpha1] : [0, 0, 0, 0]));
            gl.activeTexture(gl.TEXTURE0 + i);
            gl.bindTexture(gl.TEXTURE_2D, textures[c.source][name]);
        });
        gl.uniform1i(loc.clmMapLow, 0);
        gl.uniform1i(loc.clmMapHigh, 1);
        gl.uniform1i(loc.uNormalMap, 2);
        gl.activeTexture(gl.TEXTURE2);
        gl.bindTexture(gl.TEXTURE_2D, normalMap ? normalMap.texture : null);
        gl.uniform1fv(loc.clmMu, mu);
        gl.uniform1fv(loc.clmLevel, level);
        gl.uniformMatrix3fv(loc.clmRotation, false, rot);
        gl.uniform3fv(loc.clmAlpha0, alpha0);
        gl.uniform3fv(loc.clmHsv, hsv);
        gl.uniform1fv(loc.clmIntensity, intensity);
        gl.uniform4fv(loc.clmSilhouette, sil);
        gl.uniform1i(loc.clmEncoded, DATA.decompositions[0].working_space === 'encoded' ? 1 : 0);
        const n = canvas.width;
        gl.uniform3f(loc.uDisk, n / 2, canvas.height / 2, Math.min(n, canvas.height) / 2);
        gl.uniform1f(loc.uFrameHeight, canvas.height);
        const mesh = meshes[state.shape];
        gl.uniform1i(loc.uMode, mesh ? 2 : state.shape === 'normalmap' ? 1 : 0);
        if (mesh) gl.enable(gl.DEPTH_TEST); else gl.disable(gl.DEPTH_TEST);
        const geometry = mesh || quad;
        gl.bindVertexArray(geometry.vao);
        gl.drawElements(gl.TRIANGLES, geometry.count, gl.UNSIGNED_INT, 0);
        gl.bindVertexArray(null);
    }

    // The current edit as clmatcap's edit JSON (clmatcap/edit/edits.py): mix first (it replaces
    // the layer), then roughness, colour, intensity, silhouette, and the light rotation last.
    function exportEdits() {
        const edits = [];
        for (const name of NAMES) {
            const c = state[name];
            if (c.source !== 0) edits.push({ op: 'mix', component: name, source: DATA.decompositions[c.source].sidecar });
        }
        for (const name of NAMES) {
            const c = state[name], comp = component(name);
            const k = Math.max(0, Math.min(comp.levels.length - 1, c.level | 0));
            if (k > 0) edits.push({ op: 'roughness', component: name, variance: comp.levels[k].variance });
            if (c.hue !== 0 || c.saturation !== 1 || c.value !== 1) {
                edits.push({ op: 'color', component: name, hue: c.hue, saturation: c.saturation, value: c.value });
            }
            if (c.intensity !== 1) edits.push({ op: 'intensity', component: name, scale: c.intensity });
            if (c.silhouette) edits.push({ op: 'silhouette', component: name, ...c.silhouette });
        }
        const aa = axisAngle(state.rotation);
        if (aa) edits.push({ op: 'rotate', component: 'both', axis: aa.axis, degrees: aa.degrees });
        return edits;
    }

    // A state as the tests and scripts give it (viewer.py: selftest_fragment).
    function setState(s) {
        state.shape = s.shape || 'sphere';
        state.size = s.size || DATA.size;
        state.rotation = identity();
        for (const r of s.rotate || []) state.rotation = matmul(rotationMatrix(r.axis, r.degrees), state.rotation);
        for (const name of NAMES) state[name] = Object.assign(defaultComponent(), s[name] || {});
        syncControls();
    }

    // ------------------------------------------------------------------ controls
    let pending = false;
    const recent = [];   // the last frame times (ms), for the median shown
    function timedDraw() {
        const t0 = performance.now();
        draw();
        gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4)); // wait for the frame
        recent.push(performance.now() - t0);
        if (recent.length > 15) recent.shift();
    }
    function showInfo() {
        const sorted = [...recent].sort((a, b) => a - b);
        const median = sorted[sorted.length >> 1];
        $('frame-time').textContent = `frame ${median.toFixed(1)} ms at ${canvas.width}×${canvas.height} (median of ${sorted.length})`;
        $('edit-json').value = JSON.stringify(exportEdits(), null, 1);
        const aa = axisAngle(state.rotation);
        $('rotation').textContent = aa ? `light: ${aa.degrees.toFixed(1)}° about (${aa.axis.map((v) => v.toFixed(2)).join(', ')})` : 'light: as captured';
    }
    function requestDraw() {
        if (pending) return;
        pending = true;
        requestAnimationFrame(() => {
            pending = false;
            timedDraw();
            showInfo();
        });
    }
    // The first frames compile and upload: time a few after them, so the figure shown is the steady one.
    function warmUp() {
        draw();
        gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
        for (let i = 0; i < 5; i++) timedDraw();
        showInfo();
    }

    const syncers = [];
    function slider(parent, label, min, max, step, get, set, format) {
        const row = document.createElement('label');
        const input = Object.assign(document.createElement('input'), { type: 'range', min, max, step });
        const out = document.createElement('output');
        row.append(label, input, out);
        parent.append(row);
        const sync = () => { input.value = get(); out.textContent = format ? format(get()) : (+get()).toFixed(2); };
        input.addEventListener('input', () => { set(+input.value); sync(); requestDraw(); });
        syncers.push(sync);
        return row;
    }
    function buildComponentControls() {
        const host = $('components');
        for (const name of NAMES) {
            const box = document.createElement('fieldset');
            box.innerHTML = `<legend>${name === 'low' ? 'Low (diffuse-like)' : 'High (specular-like)'}</legend>`;
            if (DATA.decompositions.length > 1) {
                const row = document.createElement('label');
                const select = document.createElement('select');
                DATA.decompositions.forEach((d, i) => select.append(new Option(d.name, i)));
                row.append('From', select, document.createElement('span'));
                select.addEventListener('change', () => { state[name].source = +select.value; syncControls(); requestDraw(); });
                syncers.push(() => { select.value = state[name].source; });
                box.append(row);
            }
            const c = () => state[name];
            slider(box, 'Hue (°)', -180, 180, 1, () => c().hue, (v) => { c().hue = v; }, (v) => v.toFixed(0));
            slider(box, 'Saturation ×', 0, 2, 0.01, () => c().saturation, (v) => { c().saturation = v; });
            slider(box, 'Value ×', 0, 2, 0.01, () => c().value, (v) => { c().value = v; });
            slider(box, 'Intensity ×', 0, 3, 0.01, () => c().intensity, (v) => { c().intensity = v; });
            const levels = () => component(name).levels;
            slider(box, 'Roughness', 0, levels().length - 1, 1, () => c().level, (v) => { c().level = v; },
                (v) => { const l = levels()[v]; return `+${l.variance}`; });
            const silRow = document.createElement('label');
            const check = Object.assign(document.createElement('input'), { type: 'checkbox' });
            silRow.append('Silhouette', check, document.createElement('span'));
            box.append(silRow);
            const silDefault = { theta0: 60, m1: 0, alpha1: 0.5 };
            let silKeep = { ...silDefault };
            check.addEventListener('change', () => { c().silhouette = check.checked ? { ...silKeep } : null; syncControls(); requestDraw(); });
            syncers.push(() => { check.checked = !!c().silhouette; });
            const silGet = (k) => () => (c().silhouette || silKeep)[k];
            const silSet = (k) => (v) => { silKeep[k] = v; if (c().silhouette) c().silhouette[k] = v; };
            slider(box, 'θ0 (°)', 0, 89, 1, silGet('theta0'), silSet('theta0'), (v) => v.toFixed(0));
            slider(box, 'm1', -2, 2, 0.01, silGet('m1'), silSet('m1'));
            slider(box, 'α1', 0, 2, 0.01, silGet('alpha1'), silSet('alpha1'));
            host.append(box);
        }
    }
    function syncControls() {
        for (const s of syncers) s();
        $('shape').value = state.shape;
    }

    function buildShapeControls() {
        const select = $('shape');
        select.append(new Option('sphere', 'sphere'));
        for (const kind of Object.keys(DATA.meshes)) select.append(new Option(`mesh: ${kind}`, kind));
        select.addEventListener('change', () => { state.shape = select.value; requestDraw(); });
        $('reset-light').addEventListener('click', () => { state.rotation = identity(); requestDraw(); });
        $('reset-all').addEventListener('click', () => { setState({}); requestDraw(); });
        $('export').addEventListener('click', () => {
            const text = JSON.stringify(exportEdits(), null, 1) + '\n';
            const a = Object.assign(document.createElement('a'), {
                href: URL.createObjectURL(new Blob([text], { type: 'application/json' })),
                download: `${DATA.decompositions[0].name}.edit.json`,
            });
            document.body.append(a);
            a.click();
            a.remove();
        });
        let drag = null;
        canvas.addEventListener('pointerdown', (e) => { drag = { x: e.clientX, y: e.clientY }; canvas.setPointerCapture(e.pointerId); });
        canvas.addEventListener('pointerup', () => { drag = null; });
        canvas.addEventListener('pointermove', (e) => {
            if (!drag) return;
            const dx = (e.clientX - drag.x) * 0.5, dy = (e.clientY - drag.y) * 0.5; // degrees per pixel
            drag = { x: e.clientX, y: e.clientY };
            const axis = $('axis').value;
            // a light seen at d is seen at R d: +y turns the front toward +x (right), +x turns it down
            let r = identity();
            if (axis === 'xy') r = matmul(rotationMatrix('y', dx), rotationMatrix('x', dy));
            else if (axis === 'z') r = rotationMatrix('z', -dx);
            else r = rotationMatrix(axis, axis === 'x' ? dy : dx);
            state.rotation = matmul(r, state.rotation);
            requestDraw();
        });
    }

    // A dropped PNG normal map: n = 2 c - 1 (0.5 n + 0.5 encoding), mask from a varying alpha (> 0.5),
    // else |n| within 0.1 of 1 and n_z > 0 (clmatcap.io.normalmap.read_normal_map's rules).
    function setNormalMap(px, w, h) {
        let alphaVaries = false;
        for (let i = 3; i < px.length; i += 4) if (px[i] !== px[3]) { alphaVaries = true; break; }
        const out = new Float32Array(w * h * 4);
        for (let j = 0; j < h; j++) {
            for (let i = 0; i < w; i++) {
                const src = 4 * (j * w + i), dst = 4 * ((h - 1 - j) * w + i); // rows bottom-up
                const n = [0, 1, 2].map((k) => px[src + k] / 255 * 2 - 1);
                const len = Math.hypot(...n);
                const inside = alphaVaries ? px[src + 3] / 255 > 0.5 : Math.abs(len - 1) < 0.1 && n[2] > 0;
                if (inside && len > 1e-6) { out[dst] = n[0]; out[dst + 1] = n[1]; out[dst + 2] = n[2]; out[dst + 3] = 1; }
            }
        }
        const t = gl.createTexture();
        gl.bindTexture(gl.TEXTURE_2D, t);
        gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, w, h, 0, gl.RGBA, gl.FLOAT, out);
        for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, p, gl.NEAREST);
        if (normalMap) gl.deleteTexture(normalMap.texture);
        normalMap = { texture: t, width: w, height: h };
        const select = $('shape');
        if (![...select.options].some((o) => o.value === 'normalmap')) select.append(new Option('dropped normal map', 'normalmap'));
    }
    async function loadNormalMap(blob) {
        const bitmap = await createImageBitmap(blob, { premultiplyAlpha: 'none', colorSpaceConversion: 'none' });
        const w = bitmap.width, h = bitmap.height;
        const c2d = Object.assign(document.createElement('canvas'), { width: w, height: h }).getContext('2d');
        c2d.drawImage(bitmap, 0, 0);
        setNormalMap(c2d.getImageData(0, 0, w, h).data, w, h);
        return [w, h];
    }
    async function dropNormalMap(file) {
        const [w, h] = await loadNormalMap(file);
        state.shape = 'normalmap';
        syncControls();
        requestDraw();
        setStatus(`normal map ${file.name}: ${w}×${h}`);
    }
    function buildDrop() {
        document.addEventListener('dragover', (e) => { e.preventDefault(); canvas.classList.add('drop'); });
        document.addEventListener('dragleave', () => canvas.classList.remove('drop'));
        document.addEventListener('drop', (e) => {
            e.preventDefault();
            canvas.classList.remove('drop');
            const file = e.dataTransfer.files[0];
            if (file) dropNormalMap(file).catch((err) => setStatus(`${file.name}: not a readable image (${err.message})`));
        });
    }

    function showOriginal() {
        const original = DATA.decompositions[0].original;
        if (original) $('original').src = original;
        else { $('original').hidden = true; $('original-caption').textContent = 'Original MatCap: file not found'; }
    }

    // ------------------------------------------------------------------ self-test
    function readRgba() {
        const w = canvas.width, h = canvas.height;
        const raw = new Uint8Array(w * h * 4);
        gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, raw);
        const rows = new Uint8Array(raw.length);
        for (let j = 0; j < h; j++) rows.set(raw.subarray((h - 1 - j) * w * 4, (h - j) * w * 4), j * w * 4);
        return { width: w, height: h, rgba: bytesB64(rows) };
    }
    // Cases with "normals" (a base64 PNG) go through the dropped-normal-map path, asynchronously.
    async function selftest(spec) {
        const report = { cases: [], errors };
        const ext = gl.getExtension('WEBGL_debug_renderer_info');
        report.renderer = ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
        for (const c of spec.cases) {
            if (c.normals) await loadNormalMap(new Blob([b64bytes(c.normals)], { type: 'image/png' }));
            setState(c.normals ? { ...c, shape: 'normalmap' } : c);
            draw();
            report.cases.push({ ...readRgba(), edits: exportEdits() });
        }
        const times = [];
        for (let i = 0; i < (spec.frames || 0); i++) {
            const t0 = performance.now();
            draw();
            gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
            times.push(performance.now() - t0);
        }
        times.sort((a, b) => a - b);
        report.frame_ms = times.length ? { median: times[times.length >> 1], min: times[0], frames: times.length,
            width: canvas.width, height: canvas.height } : null;
        const err = gl.getError();
        if (err !== gl.NO_ERROR) errors.push('WebGL error 0x' + err.toString(16));
        return report;
    }

    function start() {
        if (!gl) return;
        try {
            setup();
            buildShapeControls();
            buildComponentControls();
            buildDrop();
            showOriginal();
            syncControls();
            const decode = (text) => JSON.parse(atob(text.replace(/-/g, '+').replace(/_/g, '/')));
            const m = location.hash.match(/^#(selftest|state)=(.+)$/);
            if (m && m[1] === 'state') setState(decode(m[2]));
            if (m && m[1] === 'selftest') {
                const out = $('clmatcap-selftest');
                selftest(decode(m[2])).then((report) => { out.textContent = JSON.stringify(report); }, (err) => {
                    errors.push(String(err && err.message ? err.message : err));
                    out.textContent = JSON.stringify({ cases: [], errors });
                });
            }
            warmUp();
            setStatus(`${DATA.decompositions.map((d) => d.name).join(', ')} · clmatcap ${DATA.version}`);
        } catch (err) {
            errors.push(String(err && err.message ? err.message : err));
            setStatus('error: ' + err.message);
            const out = $('clmatcap-selftest');
            out.textContent = JSON.stringify({ cases: [], errors });
            consoleError(err);
        }
    }
    window.clmatcapViewer = { setState, exportEdits, draw, state };
    start();
})();
