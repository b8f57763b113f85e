// Uploads from the pages by tus 1.0 (tus-js-client): a file goes in chunks, each acknowledged once it is on the
// server's disk, so a dropped connection or a reloaded page costs at most one chunk. The browser remembers each
// upload's address under the file's fingerprint (name, type, size, modification time, endpoint): choosing the
// same file again after an interruption goes on from where the server stands.
import { Upload, type HttpResponse } from "tus-js-client";

export interface UploadRequest {
  sessionId: string;
  kind: string;
  file: File;
  csrf: string | null;
  onProgress: (fraction: number) => void;
}

/// Why an upload did not become an asset, as the server's problem document says it where there is one.
export class UploadRefused extends Error {
  constructor(message: string, readonly code: string | null) {
    super(message);
  }
}

/// 8 MiB: large enough that a gigabyte is 128 requests, small enough that a drop loses little.
const CHUNK_BYTES = 8 * 1024 * 1024;

function refusal(body: string | undefined, fallback: string): UploadRefused {
  try {
    const problem = JSON.parse(body ?? "") as { detail?: string; code?: string };
    if (problem.detail) return new UploadRefused(`${problem.detail} (${problem.code ?? "error"})`, problem.code ?? null);
  } catch {
    // not a problem document
  }
  return new UploadRefused(fallback, null);
}

/// Sends the file and resolves to the id of the asset it became (resuming an earlier upload of the same file).
export async function resumableUpload(request: UploadRequest): Promise<string> {
  const headers: Record<string, string> = {};
  if (request.csrf) headers["x-csrf-token"] = request.csrf;
  let assetId: string | null = null;
  return new Promise((resolve, reject) => {
    const upload = new Upload(request.file, {
      endpoint: `/api/v1/sessions/${request.sessionId}/uploads`,
      chunkSize: CHUNK_BYTES,
      retryDelays: [0, 1000, 3000, 5000],
      storeFingerprintForResuming: true,
      removeFingerprintOnSuccess: true,
      metadata: {
        filename: request.file.name,
        kind: request.kind,
        filetype: request.file.type || "application/octet-stream",
      },
      headers,
      onProgress: (sent, total) => request.onProgress(total > 0 ? sent / total : 0),
      onAfterResponse: (_req, res: HttpResponse) => {
        const id = res.getHeader("carina-asset-id");
        if (id) assetId = id;
      },
      onError: (error) => {
        const response = "originalResponse" in error ? (error as { originalResponse: HttpResponse | null }).originalResponse : null;
        reject(refusal(response?.getBody(), error.message));
      },
      onSuccess: () => {
        if (assetId) {
          resolve(assetId);
          return;
        }
        // Resumed with nothing left to send: the upload's record names its asset.
        const named = upload.url
          ? fetch(upload.url).then((r) => r.json() as Promise<{ asset_id?: string }>)
          : Promise.resolve({} as { asset_id?: string });
        named
          .then((status) => {
            if (status.asset_id) resolve(status.asset_id);
            else reject(new UploadRefused("the upload finished but the server names no asset", null));
          })
          .catch(reject);
      },
    });
    void upload.findPreviousUploads().then((previous) => {
      const last = previous[0];
      if (last) upload.resumeFromPreviousUpload(last);
      upload.start();
    });
  });
}
