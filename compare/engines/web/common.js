// What both engine pages share: fetching the job's environment, posting the pixels, timing.

/** Float32Array of the raw little-endian float32 file at url (the environment's faces). */
export async function fetchFloats(url) {
    const response = await fetch(url);
    if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
    return new Float32Array(await response.arrayBuffer());
}

/** POST a Float32Array's bytes to url (the job's readback URL), raw, as a Blob (a typed array body is slower). */
export async function postFloats(url, floats) {
    const response = await fetch(url, { method: "POST", body: new Blob([floats]) });
    if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
}

/** Seconds since an earlier now(). */
export function since(start) {
    return (performance.now() - start) / 1000;
}

/** The job's object name of a node: the nearest ancestor (or itself) named in job.materials. */
export function objectOf(node, materials) {
    for (let n = node; n; n = n.parent) {
        if (n.name && Object.prototype.hasOwnProperty.call(materials, n.name)) return n.name;
    }
    return null;
}

/** The unmasked WebGL renderer string (e.g. ANGLE's SwiftShader device), else the masked one. */
export function glRenderer(gl) {
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    return String(gl.getParameter(info ? info.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
}
